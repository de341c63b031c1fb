"""An ImageItem that paints B, G, R, X frames as Qt's own RGB32 images, without converting,
and says when it has painted one.

pyqtgraph hands an (H, W, 3) uint8 frame to Qt as a ``Format_RGB888`` QImage, and the
raster paint engine converts such an image to its native 32-bit layout on every paint:
a few milliseconds of the GUI thread per step at 640x480, more at 1080p. A frame held as
B, G, R, 255 bytes (the annotation frame cache's ``chunks`` decoder converts it in its
own threads) *is* ``Format_RGB32`` on a little-endian machine: wrapped in a QImage
without a copy, Qt paints it as it is.
"""

from __future__ import annotations

import sys

import numpy as np
import pyqtgraph as pg
from PySide6.QtGui import QImage


class FrameImageItem(pg.ImageItem):
    """``pg.ImageItem`` plus :meth:`set_frame`, which takes RGB or B,G,R,X uint8 frames."""

    def __init__(self, *args, **kwargs):
        super().__init__(*args, **kwargs)
        self._bgrx = False
        self.on_painted = None  # called after each paint of the frame (the frame cache waits for it)

    def paint(self, painter, *args) -> None:
        super().paint(painter, *args)
        if self.on_painted is not None:
            self.on_painted()

    def set_frame(self, frame: np.ndarray) -> None:
        """Show ``frame``: (H, W, 3) RGB, or (H, W, 4) B, G, R, X (see the module doc)."""
        self._bgrx = frame.ndim == 3 and frame.shape[2] == 4 and frame.dtype == np.uint8 and sys.byteorder == "little"
        if frame.ndim == 3 and frame.shape[2] == 4 and not self._bgrx:
            frame = np.ascontiguousarray(frame[..., 2::-1])  # a big-endian machine: plain RGB
        self.setImage(frame, autoLevels=False)

    def render(self) -> None:
        image = self.image
        if not self._bgrx or image is None or self.autoDownsample or not image.flags.c_contiguous:
            return super().render()
        h, w = image.shape[:2]
        # a view on the frame's own bytes: the frame stays referenced by self.image
        self.qimage = QImage(image.data, w, h, 4 * w, QImage.Format.Format_RGB32)
        self._renderRequired = False
        self._unrenderable = False
