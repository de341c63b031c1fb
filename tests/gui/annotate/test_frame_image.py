"""Frames held as B,G,R,X paint as the same pixels as RGB frames, without a conversion."""

import numpy as np
import pyqtgraph as pg
from PySide6.QtCore import QRectF
from PySide6.QtGui import QImage, QPainter

from usdemo.gui.annotate.frame_image import FrameImageItem


def _painted(item, w, h) -> np.ndarray:
    target = QImage(w, h, QImage.Format.Format_RGB32)
    p = QPainter(target)
    item.paint(p)
    p.end()
    ptr = target.constBits()
    bgra = np.frombuffer(ptr, np.uint8, count=target.sizeInBytes()).reshape(h, target.bytesPerLine() // 4, 4)[:, :w]
    return bgra[..., 2::-1].copy()


def test_bgrx_frame_paints_like_the_rgb_frame(qtbot):
    rng = np.random.default_rng(0)
    rgb = rng.integers(0, 256, (6, 8, 3), dtype=np.uint8)
    bgrx = np.concatenate([rgb[..., ::-1], np.full((6, 8, 1), 255, np.uint8)], axis=2)
    bgrx.flags.writeable = False  # as the frame cache hands it over
    plain, fast = pg.ImageItem(axisOrder="row-major"), FrameImageItem(axisOrder="row-major")
    plain.setImage(rgb, autoLevels=False)
    fast.set_frame(bgrx)
    np.testing.assert_array_equal(_painted(fast, 8, 6), _painted(plain, 8, 6))
    np.testing.assert_array_equal(_painted(fast, 8, 6), rgb)
    assert fast.qimage.format() == QImage.Format.Format_RGB32  # Qt's own layout: nothing to convert
    fast.set_frame(rgb)  # plain RGB still works
    np.testing.assert_array_equal(_painted(fast, 8, 6), rgb)
    assert QRectF(fast.boundingRect()).width() == 8
