"""The live ultrasound video with the recorded region of interest drawn on it, editable.

The frame is shown whole; the yellow rectangle is the part that goes into the file. Drag
it or its corner handles; the edit is sent when the mouse is released. During a
recording the recorded region cannot change (the file's frames keep one shape): the new
one waits, drawn dashed over the region still being recorded.
"""

from __future__ import annotations

import numpy as np
import pyqtgraph as pg
from PySide6.QtCore import QRectF, Qt, Signal
from PySide6.QtGui import QPen, QColor
from PySide6.QtWidgets import QGraphicsRectItem

ROI_COLOUR = "#ffd000"
MIN_SIDE = 16  # pixels: a smaller region is too small to judge image quality on


class VideoView(pg.GraphicsLayoutWidget):
    roi_edited = Signal(object)  # (x, y, w, h) in frame pixels, or None for the whole frame

    def __init__(self, parent=None):
        super().__init__(parent)
        self.setBackground("k")
        self.ci.setContentsMargins(0, 0, 0, 0)
        self.view = self.addViewBox(lockAspect=True, invertY=True, enableMouse=False)
        self.view.setMenuEnabled(False)
        self.image = pg.ImageItem(axisOrder="row-major")
        self.view.addItem(self.image)
        self.frame_hw: tuple[int, int] | None = None
        self.roi: pg.RectROI | None = None
        self.recorded = QGraphicsRectItem()  # the region in force while a pending one waits
        pen = QPen(QColor(ROI_COLOUR))
        pen.setCosmetic(True)
        pen.setWidth(2)
        pen.setStyle(Qt.DashLine)
        self.recorded.setPen(pen)
        self.recorded.setZValue(10)
        self.recorded.hide()
        self.view.addItem(self.recorded)
        self.message = pg.TextItem("", color="w", anchor=(0.5, 0.5))
        self.message.setZValue(20)
        self.view.addItem(self.message)
        self._last_t = None
        self._wanted = None
        self.frames_shown = 0

    # -- frames -------------------------------------------------------------------------
    def show_frame(self, t_ns: int, frame: np.ndarray) -> bool:
        """Show a frame unless it is the one already shown; True when drawn."""
        if t_ns == self._last_t:
            return False
        self._last_t = t_ns
        hw = tuple(frame.shape[:2])
        if hw != self.frame_hw:
            self._new_frame_size(hw)
        # No levels for uint8 RGB: pyqtgraph then hands the bytes to a QImage as they are,
        # where levels=(0, 255) would rescale every pixel (8 ms a 640x480 frame).
        self.image.setImage(frame, autoLevels=False)
        self.frames_shown += 1
        if self.message.toPlainText():
            self.message.setText("")
        return True

    def show_message(self, text: str) -> None:
        """Text over the (blank or frozen) video, e.g. while the rig starts."""
        self.message.setText(text)
        w, h = (self.frame_hw[1], self.frame_hw[0]) if self.frame_hw else (640, 480)
        if self.frame_hw is None:
            self.view.setRange(QRectF(0, 0, w, h), padding=0)
        self.message.setPos(w / 2, h / 2)

    def _new_frame_size(self, hw: tuple[int, int]) -> None:
        self.frame_hw = hw
        self.view.setRange(QRectF(0, 0, hw[1], hw[0]), padding=0)
        wanted = self._wanted
        self.set_roi(wanted if wanted is not None and _fits(wanted, hw) else None)

    # -- the region of interest ---------------------------------------------------------------
    def set_roi(self, roi) -> None:
        """Draw ``roi`` (None: the whole frame) as the editable rectangle."""
        self._wanted = None if roi is None else tuple(int(v) for v in roi)
        if self.frame_hw is None:
            return  # drawn when the first frame tells the size
        h, w = self.frame_hw
        x, y, rw, rh = roi if roi is not None else (0, 0, w, h)
        if self.roi is None:
            self.roi = pg.RectROI((x, y), (rw, rh), pen=pg.mkPen(ROI_COLOUR, width=2), movable=True,
                                  maxBounds=QRectF(0, 0, w, h), snapSize=1.0, translateSnap=True,
                                  scaleSnap=True, sideScalers=True)
            self.roi.setZValue(11)
            self.roi.addScaleHandle([0, 0], [1, 1])
            self.roi.addScaleHandle([1, 0], [0, 1])
            self.roi.addScaleHandle([0, 1], [1, 0])
            self.roi.sigRegionChangeFinished.connect(self._edited)
            self.view.addItem(self.roi)
        else:
            self.roi.maxBounds = QRectF(0, 0, w, h)
            self.roi.setPos((x, y), update=False, finish=False)
            self.roi.setSize((rw, rh), finish=False)

    def _roi_tuple(self) -> tuple[int, int, int, int] | None:
        """The rectangle as whole pixels inside the frame; None when it covers the frame."""
        h, w = self.frame_hw
        pos, size = self.roi.pos(), self.roi.size()
        x0 = int(np.clip(round(pos.x()), 0, w - MIN_SIDE))
        y0 = int(np.clip(round(pos.y()), 0, h - MIN_SIDE))
        x1 = int(np.clip(round(pos.x() + size.x()), x0 + MIN_SIDE, w))
        y1 = int(np.clip(round(pos.y() + size.y()), y0 + MIN_SIDE, h))
        if (x0, y0, x1, y1) == (0, 0, w, h):
            return None
        return x0, y0, x1 - x0, y1 - y0

    def _edited(self) -> None:
        if self.frame_hw is not None:
            self.roi_edited.emit(self._roi_tuple())

    def show_recorded(self, roi) -> None:
        """Dash the region being recorded (None hides it: no pending edit)."""
        if roi is None or self.frame_hw is None:
            self.recorded.hide()
            return
        x, y, w, h = roi
        self.recorded.setRect(QRectF(x, y, w, h))
        self.recorded.show()

    def recorded_roi_or_frame(self, roi):
        """``roi`` or, for None, the whole frame: what show_recorded should dash."""
        if roi is not None or self.frame_hw is None:
            return roi
        return (0, 0, self.frame_hw[1], self.frame_hw[0])


def _fits(roi, hw) -> bool:
    x, y, w, h = roi
    return x + w <= hw[1] and y + h <= hw[0]
