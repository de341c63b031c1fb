"""The timeline strip of the Annotate tab: one lane of colours per set of labels.

Each lane shows a whole recording, one colour per label (good, unacceptable, absent or
undecided); where a pixel covers several frames its colour is their mix, so a short
run of bad frames inside a good stretch still tints the strip. The cursor, the
selection, a run being labelled by a held key and the markers set while recording (a
magenta tick; M jumps to the next) are drawn over the lanes. Clicking or
dragging moves the cursor (Shift extends the selection).
"""

from __future__ import annotations

import numpy as np
from PySide6.QtCore import QRectF, Qt, Signal
from PySide6.QtGui import QColor, QImage, QPainter, QPen
from PySide6.QtWidgets import QSizePolicy, QWidget

from usdemo.annotate import ABSENT, BAD, GOOD
from usdemo.gui.palette import MARKER_COLOUR, qcolor

# Colour-blind safe (ColorBrewer Dark2): good green-teal, unacceptable orange.
COLOURS = {
    GOOD: (27, 158, 119),
    BAD: (217, 95, 2),
    ABSENT: (214, 214, 214),
}
UNDECIDED_COLOUR = (117, 112, 179)  # merged lanes: a frame the vote could not decide
LANE_HEIGHT = 16
LANE_GAP = 3
TITLE_WIDTH = 150


def lane_pixels(labels: np.ndarray, width: int, undecided: bool = False) -> np.ndarray:
    """(width, 3) uint8 colours of a lane: each pixel mixes the labels of its frames."""
    labels = np.asarray(labels)
    n, width = labels.size, max(int(width), 1)
    empty = np.array(UNDECIDED_COLOUR if undecided else COLOURS[ABSENT], dtype=np.float64)
    palette = np.array([COLOURS[GOOD], COLOURS[BAD]], dtype=np.float64)
    if n == 0:
        return np.tile(empty.astype(np.uint8), (width, 1))
    if n <= width:
        frame_of_pixel = np.minimum((np.arange(width) * n) // width, n - 1)
        lab = labels[frame_of_pixel]
        out = np.tile(empty, (width, 1))
        out[lab == GOOD] = palette[0]
        out[lab == BAD] = palette[1]
        return out.astype(np.uint8)
    edges = (np.arange(width + 1) * n) // width
    good = np.add.reduceat((labels == GOOD).astype(np.float64), edges[:-1])
    bad = np.add.reduceat((labels == BAD).astype(np.float64), edges[:-1])
    size = np.diff(edges).astype(np.float64)
    rest = size - good - bad
    mixed = (good[:, None] * palette[0] + bad[:, None] * palette[1] + rest[:, None] * empty) / size[:, None]
    return np.clip(np.round(mixed), 0, 255).astype(np.uint8)


class LabelTimeline(QWidget):
    """Lanes of labels over the whole recording, with cursor, selection and pending run."""

    frame_picked = Signal(int, bool)  # frame, extend the selection

    def __init__(self, parent=None):
        super().__init__(parent)
        self.setSizePolicy(QSizePolicy.Policy.Expanding, QSizePolicy.Policy.Fixed)
        self.setFocusPolicy(Qt.FocusPolicy.ClickFocus)
        self.setMouseTracking(False)
        self.n_frames = 0
        self._lanes: list[dict] = []
        self._cursor = 0
        self._selection: tuple[int, int] | None = None
        self._pending: tuple[int, int, int] | None = None
        self._pending_lane = 0
        self.markers: list[int] = []  # frames
        self._set_height()

    # -- content -------------------------------------------------------------------------
    def set_lanes(self, lanes: list[tuple[str, np.ndarray, bool]], pending_lane: int = 0) -> None:
        """``(title, labels, is_merged)`` per lane, top to bottom."""
        self._lanes = [{"title": t, "labels": np.asarray(lab), "merged": bool(m), "image": None} for t, lab, m in lanes]
        self.n_frames = max((lane["labels"].size for lane in self._lanes), default=0)
        self._pending_lane = pending_lane
        self._set_height()
        self.update()

    def update_lane(self, k: int, labels: np.ndarray) -> None:
        if 0 <= k < len(self._lanes):
            self._lanes[k]["labels"] = np.asarray(labels)
            self._lanes[k]["image"] = None
            self.update()

    def lane_titles(self) -> list[str]:
        return [lane["title"] for lane in self._lanes]

    def lane_colours(self, k: int) -> np.ndarray:
        """The colours lane ``k`` shows at the current width (what a test can check)."""
        lane = self._lanes[k]
        return lane_pixels(lane["labels"], self._strip_width(), lane["merged"])

    def set_markers(self, frames: list[int]) -> None:
        """Frames at which markers were set while recording."""
        self.markers = sorted(int(f) for f in frames)
        self.update()

    def set_cursor(self, frame: int) -> None:
        if frame != self._cursor:
            # Only the strips under the old and the new cursor line are repainted: the
            # lanes' images are stretched at every paint of what is dirty.
            old, self._cursor = self._cursor, frame
            for f in (old, frame):
                x = int(round(self._x_of(f + 0.5)))
                self.update(x - 3, 0, 7, self.height())

    def set_selection(self, selection: tuple[int, int] | None) -> None:
        self._selection = selection
        self.update()

    def set_pending(self, pending: tuple[int, int, int] | None) -> None:
        self._pending = pending
        self.update()

    # -- geometry ------------------------------------------------------------------------
    def _set_height(self) -> None:
        lanes = max(len(self._lanes), 1)
        self.setFixedHeight(lanes * (LANE_HEIGHT + LANE_GAP) + 8)

    def _strip_width(self) -> int:
        return max(self.width() - TITLE_WIDTH - 8, 1)

    def _x_of(self, frame: float) -> float:
        return TITLE_WIDTH + frame * self._strip_width() / max(self.n_frames, 1)

    def frame_at(self, x: float) -> int:
        frame = int((x - TITLE_WIDTH) * max(self.n_frames, 1) / self._strip_width())
        return min(max(frame, 0), max(self.n_frames - 1, 0))

    def resizeEvent(self, event) -> None:
        for lane in self._lanes:
            lane["image"] = None
        super().resizeEvent(event)

    # -- drawing -------------------------------------------------------------------------
    def _lane_image(self, lane: dict) -> QImage:
        if lane["image"] is None:
            pixels = np.ascontiguousarray(lane_pixels(lane["labels"], self._strip_width(), lane["merged"])[None, :, :])
            h, w, _ = pixels.shape
            lane["image"] = QImage(pixels.data, w, h, 3 * w, QImage.Format.Format_RGB888).copy()
        return lane["image"]

    def paintEvent(self, event) -> None:
        painter = QPainter(self)
        palette = self.palette()
        painter.setPen(palette.color(palette.ColorRole.WindowText))
        strip = self._strip_width()
        for k, lane in enumerate(self._lanes):
            top = 4 + k * (LANE_HEIGHT + LANE_GAP)
            painter.drawText(QRectF(4, top, TITLE_WIDTH - 10, LANE_HEIGHT), Qt.AlignmentFlag.AlignRight | Qt.AlignmentFlag.AlignVCenter, lane["title"])
            painter.drawImage(QRectF(TITLE_WIDTH, top, strip, LANE_HEIGHT), self._lane_image(lane))
        if not self._lanes or self.n_frames == 0:
            painter.end()
            return
        bottom = 4 + len(self._lanes) * (LANE_HEIGHT + LANE_GAP) - LANE_GAP
        if self._pending is not None and self._pending_lane < len(self._lanes):
            start, stop, value = self._pending
            top = 4 + self._pending_lane * (LANE_HEIGHT + LANE_GAP)
            x0, x1 = self._x_of(start), self._x_of(stop)
            painter.fillRect(QRectF(x0, top + 3, max(x1 - x0, 2.0), LANE_HEIGHT - 6), QColor(*COLOURS[value]).lighter(130))
        if self._selection is not None:
            x0, x1 = self._x_of(self._selection[0]), self._x_of(self._selection[1])
            painter.fillRect(QRectF(x0, 2, max(x1 - x0, 2.0), bottom), QColor(40, 110, 230, 70))
            painter.setPen(QPen(QColor(40, 110, 230), 1))
            painter.drawRect(QRectF(x0, 2, max(x1 - x0, 2.0), bottom))
        painter.setPen(QPen(qcolor(MARKER_COLOUR), 2))
        for frame in self.markers:
            mx = int(round(self._x_of(frame + 0.5)))
            painter.drawLine(mx, 0, mx, int(bottom + 4))
        x = self._x_of(self._cursor + 0.5)
        painter.setPen(QPen(QColor(20, 20, 20), 2))
        painter.drawLine(int(round(x)), 0, int(round(x)), int(bottom + 4))
        painter.end()

    # -- mouse ---------------------------------------------------------------------------
    def mousePressEvent(self, event) -> None:
        if event.button() == Qt.MouseButton.LeftButton and self.n_frames:
            extend = bool(event.modifiers() & Qt.KeyboardModifier.ShiftModifier)
            self.frame_picked.emit(self.frame_at(event.position().x()), extend)

    def mouseMoveEvent(self, event) -> None:
        if event.buttons() & Qt.MouseButton.LeftButton and self.n_frames:
            # Dragging sweeps a selection from where the press was.
            self.frame_picked.emit(self.frame_at(event.position().x()), True)
