"""The guide view's instruments: Q gauge, orientation (tilt/roll/pitch and the turn), force bars, candidate cloud."""

from __future__ import annotations

import math

import numpy as np
import pyqtgraph as pg
from PySide6.QtCore import QEvent, QObject, QRectF, Qt
from PySide6.QtGui import QColor, QFont, QPainter, QPen
from PySide6.QtWidgets import QSizePolicy, QWidget

from usdemo.quaternion import ANGLE_NAMES

CURRENT, PROPOSED = "#7f7f7f", "#1f77b4"


def q_colour(q: float) -> QColor:
    """Red (bad) through amber to green (good)."""
    q = 0.0 if not math.isfinite(q) else min(1.0, max(0.0, q))
    return QColor.fromHsvF(q / 3.0, 0.85, 0.85)


class QGauge(QWidget):
    """A half-dial: the current frame's Q, the proposal's Q as a tick."""

    def __init__(self, parent=None):
        super().__init__(parent)
        self.q, self.q_proposed = math.nan, math.nan
        self.setMinimumSize(180, 110)
        self.setSizePolicy(QSizePolicy.Preferred, QSizePolicy.Fixed)

    def set_values(self, q: float, q_proposed: float) -> None:
        self.q, self.q_proposed = q, q_proposed
        self.update()

    def paintEvent(self, event) -> None:
        p = QPainter(self)
        p.setRenderHint(QPainter.Antialiasing)
        w, h = self.width(), self.height()
        r = min(w / 2 - 10, h - 30)
        box = QRectF(w / 2 - r, 10, 2 * r, 2 * r)
        p.setPen(QPen(QColor("#ddd"), 14, Qt.SolidLine, Qt.FlatCap))
        p.drawArc(box, 0, 180 * 16)
        if math.isfinite(self.q):
            p.setPen(QPen(q_colour(self.q), 14, Qt.SolidLine, Qt.FlatCap))
            p.drawArc(box, 180 * 16, -int(180 * 16 * min(1.0, max(0.0, self.q))))
        if math.isfinite(self.q_proposed):
            a = math.pi * (1.0 - min(1.0, max(0.0, self.q_proposed)))
            cx, cy = w / 2, 10 + r
            p.setPen(QPen(QColor(PROPOSED), 3))
            p.drawLine(int(cx + (r - 12) * math.cos(a)), int(cy - (r - 12) * math.sin(a)),
                       int(cx + (r + 9) * math.cos(a)), int(cy - (r + 9) * math.sin(a)))
        p.setPen(QColor("#222"))
        font = QFont()
        font.setPointSize(15)
        font.setBold(True)
        p.setFont(font)
        text = "Q –" if not math.isfinite(self.q) else f"Q {self.q:.2f}"
        p.drawText(QRectF(0, 10 + r - 30, w, 30), Qt.AlignCenter, text)
        font.setPointSize(9)
        font.setBold(False)
        p.setFont(font)
        sub = "" if not math.isfinite(self.q_proposed) else f"proposal {self.q_proposed:.2f}"
        p.drawText(QRectF(0, 10 + r, w, 18), Qt.AlignCenter, sub)
        p.end()


def steady_range(shown: tuple[float, float] | None, low: float, high: float, margin: float = 0.25,
                 loose: float = 3.0) -> tuple[float, float] | None:
    """A new axis range for values within [low, high], or None to keep ``shown``: it is kept while it holds
    them and is no more than ``loose`` times their span, and a new one has ``margin`` of their span either side.
    An axis whose range changes regenerates its ticks and labels when painted, which is most of what a
    plot costs the GUI thread: live guidance draws up to ten decisions a second."""
    span = max(high - low, 1e-9)
    if shown is not None and shown[0] <= low and high <= shown[1] and shown[1] - shown[0] <= loose * (1 + 2 * margin) * span:
        return None
    return low - margin * span, high + margin * span


def plain_axes(plot: pg.PlotWidget) -> None:
    """Axes in the units they are labelled with: no automatic "(x0.001)" rescaling (an empty
    plot would otherwise show one at +-400)."""
    for axis in ("left", "bottom"):
        plot.getAxis(axis).enableAutoSIPrefix(False)


class OrientationView(pg.PlotWidget):
    """Roll against pitch (degrees, usdemo.quaternion's convention): an arrow from where the probe is to the proposal."""

    def __init__(self, parent=None):
        super().__init__(parent=parent, title="Orientation (°): now ● → proposed ▲")
        plain_axes(self)
        self.setBackground("w")
        self.showGrid(x=True, y=True, alpha=0.3)
        self.setLabel("bottom", "roll (°)")
        self.setLabel("left", "pitch (°)")
        self.setAspectLocked(True)
        self.line = self.plot([], [], pen=pg.mkPen(PROPOSED, width=2))
        self.current = pg.ScatterPlotItem(size=14, brush=pg.mkBrush(CURRENT), pen=None)
        self.proposed = pg.ScatterPlotItem(size=14, brush=pg.mkBrush(PROPOSED), pen=None, symbol="t1")
        self.arrow = pg.ArrowItem(headLen=16, brush=PROPOSED, pen=None)
        for item in (self.current, self.proposed, self.arrow):
            self.addItem(item)
        self.text = pg.TextItem(color="#222", anchor=(0, 0))
        self.addItem(self.text)
        self.shown: tuple[float, float, float] | None = None  # (roll, pitch, half-width) of the square shown

    def set_angles(self, current: np.ndarray, proposed: np.ndarray, turn_deg: float, turn=None) -> None:
        """``turn``: the move as tilt and twist (usdemo.guide.advice.Turn), shown above the angles."""
        (t0, r0, p0), (t1, r1, p1) = current, proposed
        self.current.setData([r0], [p0])
        self.proposed.setData([r1], [p1])
        self.line.setData([r0, r1], [p0, p1])
        self.arrow.setPos(r1, p1)
        self.arrow.setStyle(angle=180 - math.degrees(math.atan2(p1 - p0, r1 - r0)) if turn_deg > 1e-6 else 0)
        self.arrow.setVisible(turn_deg > 1e-6)
        span = max(6.0, 1.5 * max(abs(r1 - r0), abs(p1 - p0)))
        # The square around the probe moves only when a point nears its edge or the move outgrows (or is
        # lost in) it: a new range each decision would rebuild both axes at every paint (steady_range).
        shown = self.shown
        if (shown is None or not span <= shown[2] <= 2.5 * span
                or max(abs(r0 - shown[0]), abs(r1 - shown[0]), abs(p0 - shown[1]), abs(p1 - shown[1])) > 0.8 * shown[2]):
            shown = self.shown = (r0, p0, 1.25 * span)
            self.setXRange(r0 - shown[2], r0 + shown[2], padding=0)
            self.setYRange(p0 - shown[2], p0 + shown[2], padding=0)
        names = ANGLE_NAMES
        head = f"turn {turn_deg:.1f}°" if turn is None else _turn_lines(turn)
        self.text.setText(f"{head}\n{names[0]} {t0:.1f}° → {t1:.1f}°\n{names[1]} {r0:.1f}° → {r1:.1f}°\n"
                          f"{names[2]} {p0:.1f}° → {p1:.1f}°")
        self.text.setPos(shown[0] - shown[2], shown[1] + shown[2])


def _turn_lines(turn) -> str:
    """Tilt (with the side the beam tips toward) and twist about the beam, one line each."""
    tilt = f"tilt {turn.tilt_deg:.1f}° toward {turn.toward}" if turn.toward else "no tilt"
    if abs(turn.twist_deg) < 0.05:
        return f"{tilt}\nno twist"
    return f"{tilt}\ntwist {abs(turn.twist_deg):.1f}° {'clockwise' if turn.twist_deg > 0 else 'anticlockwise'}"


class ForceBars(pg.PlotWidget):
    """Measured (grey) and proposed (blue) wrench per axis, Fz first; torques in N·dm (N·m × 10) so they show beside forces."""

    def __init__(self, parent=None):
        super().__init__(parent=parent, title="Force: measured (grey), target (blue)")
        plain_axes(self)
        self.setBackground("w")
        self.showGrid(y=True, alpha=0.3)
        self.current = pg.BarGraphItem(x=np.arange(6) - 0.18, height=np.zeros(6), width=0.34, brush=CURRENT)
        self.proposed = pg.BarGraphItem(x=np.arange(6) + 0.18, height=np.zeros(6), width=0.34, brush=PROPOSED)
        self.addItem(self.current)
        self.addItem(self.proposed)
        self.names = ("Fz", "Fx", "Fy", "Tx", "Ty", "Tz")
        self.getAxis("bottom").setTicks([list(enumerate(self.names))])
        self.setLabel("left", "N  (torques N·dm)")
        self.setXRange(-0.6, 5.6, padding=0)
        self.shown: tuple[float, float] | None = None  # the y range shown (steady_range)

    def set_forces(self, names, current: np.ndarray, proposed: np.ndarray) -> None:
        scale = np.array([1, 1, 1, 10, 10, 10], dtype=float)  # N·m -> N·dm: torques visible beside forces
        heights = np.asarray(current, float) * scale, np.asarray(proposed, float) * scale
        self.current.setOpts(height=heights[0])
        self.proposed.setOpts(height=heights[1])
        values = np.concatenate([heights[0], heights[1], [0.0]])
        values = values[np.isfinite(values)]
        new = steady_range(self.shown, float(values.min()), float(values.max())) if len(values) else None
        if new is not None:
            self.shown = new
            self.setYRange(*new, padding=0)


class CandidateCloud(pg.PlotWidget):
    """Candidates' orientation offsets from the current pose (degrees about the probe's x and y), coloured by Q.

    Drawn as one small image (usdemo.guide.replay.cloud_raster, made off the GUI thread)
    through a colour table made once: a decision costs one setImage, not a brush per candidate.
    """

    def __init__(self, parent=None):
        super().__init__(parent=parent, title="Candidates: turn from now (°), colour = best Q in each cell, ★ chosen")
        plain_axes(self)
        self.setBackground("w")
        self.showGrid(x=True, y=True, alpha=0.3)
        self.setLabel("bottom", "about probe x (°)")
        self.setLabel("left", "about probe y (°)")
        self.setAspectLocked(True)
        self.image = pg.ImageItem(axisOrder="row-major")
        lut = pg.colormap.get("viridis").getLookupTable(0.0, 1.0, 255, alpha=True)
        self.lut = np.vstack([np.zeros((1, 4), np.uint8), lut.astype(np.uint8)])  # index 0: no candidate, transparent
        self.chosen = pg.ScatterPlotItem(size=22, symbol="star", brush=pg.mkBrush("#ffd700"), pen=pg.mkPen("#000"))
        self.origin = pg.ScatterPlotItem([0], [0], size=10, symbol="+", pen=pg.mkPen("#000", width=2))
        for item in (self.image, self.origin, self.chosen):
            self.addItem(item)
        self.range_text = pg.TextItem(color="#222", anchor=(0, 1))
        self.range_text.setParentItem(self.getPlotItem().vb)
        self.range_text.setPos(4, 4)
        self.range_text.setAnchor((0, 0))
        self.n = 0
        self.extent = None

    def set_candidates(self, offsets_deg: np.ndarray, q: np.ndarray, best: int, raster: dict | None = None) -> None:
        from usdemo.guide.replay import cloud_raster

        self.n = len(q)
        if not len(q):
            self.image.clear()
            self.chosen.setData([], [])
            self.range_text.setText("")
            return
        raster = raster if raster is not None else cloud_raster(offsets_deg, q)
        e = raster["extent"]
        self.image.setImage(raster["index"], lut=self.lut, levels=(0, 255), autoLevels=False)
        self.image.setRect(-e, -e, 2 * e, 2 * e)
        if e != self.extent:  # a fixed range: no auto-range pass per decision
            self.extent = e
            self.setRange(xRange=(-e, e), yRange=(-e, e), padding=0.05)
        self.range_text.setText(f"Q {raster['low']:.3f} (dark) … {raster['high']:.3f} (bright)")
        if best >= 0:
            self.chosen.setData([offsets_deg[best, 0]], [offsets_deg[best, 1]])
        else:
            self.chosen.setData([], [])


class PaintLedger(QObject):
    """Which decision each panel last painted: the view renders one decision into every panel at once,
    and draws the next only once all of them have painted the last (or they are not on screen)."""

    def __init__(self, parent=None):
        super().__init__(parent)
        self.panels: dict[QWidget, str] = {}
        self.current = 0  # the decision id the panels hold now
        self.painted: dict[str, int] = {}

    def watch(self, name: str, widget: QWidget) -> None:
        target = widget.viewport() if hasattr(widget, "viewport") else widget
        self.panels[target] = name
        self.painted[name] = 0
        target.installEventFilter(self)

    def rendered(self, decision_id: int) -> None:
        self.current = decision_id
        for target in self.panels:
            target.update()

    def eventFilter(self, obj, event) -> bool:
        if event.type() == QEvent.Paint and obj in self.panels:
            self.painted[self.panels[obj]] = self.current
        return False

    def settled(self) -> bool:
        """Every visible panel has painted the decision it holds."""
        return all(self.painted[name] == self.current for target, name in self.panels.items() if target.isVisible())
