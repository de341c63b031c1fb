"""Force and pose plots under the frame, following the Annotate tab's cursor.

Force is Fx, Fy, Fz in the probe frame; pose is tilt, roll and pitch in degrees, the one
angle convention of :mod:`usdemo.quaternion` that the Acquire tab shows live too, in the
same colours (:mod:`usdemo.gui.palette`). Each plot names its curves in a title line above
it and keeps a short axis title, so the titles never run into each other however low the
user drags the splitter; below a readable height the splitter stops.

The plots show a window of a few seconds around the cursor. Only that window's samples
are read (by the frame cache's worker, off the GUI thread), with some margin either
side, and a new window is asked for only when the view leaves what was read, so a long
recording never has to fit in memory. The cursor is an InfiniteLine in each plot;
dragging it moves the tab's cursor.

The y axes fit the samples in view, but not through pyqtgraph's auto-range: with it on,
every move of a cursor line (an item in the view) marks the whole view box for an
auto-range pass and a full repaint, axes included, about 1.5 ms of each step. The plots
fit y themselves, only when the samples or the x range change; a step then repaints
only the strips under the old and the new cursor line.
"""

from __future__ import annotations

import numpy as np
import pyqtgraph as pg
from PySide6.QtCore import Qt, Signal
from PySide6.QtWidgets import QGraphicsItem

from usdemo.gui.palette import ANGLE_COLOURS, FORCE_COLOURS, MARKER_COLOUR
from usdemo.quaternion import ANGLE_NAMES
from usdemo.recording.frame_cache import SignalWindow

DEFAULT_WINDOW_S = 10.0
FORCE_CURVES = tuple(zip(("Fx", "Fy", "Fz"), FORCE_COLOURS))
POSE_CURVES = tuple(zip(ANGLE_NAMES, ANGLE_COLOURS))
AXIS_PEN = "#505050"
AXIS_WIDTH = 58  # both plots' left axes equally wide, so their time axes line up
MIN_PLOT_HEIGHT = 110  # px per plot: below this its axis numbers crowd each other
TITLES_HEIGHT = 70  # the two title lines and the time axis under the plots
POSE_CONVENTION = "tilt of the probe axis from vertical, then roll (about x) and pitch (about y), z-y-x Euler"


def _title(what: str, curves, unit: str) -> str:
    names = "&nbsp;&nbsp;".join(f"<span style='color:{colour}'><b>{name}</b></span>" for name, colour in curves)
    return f"<b>{what}</b> <span style='color:#555'>({unit})</span>&nbsp;&nbsp;{names}"


class SignalPlots(pg.GraphicsLayoutWidget):
    """Contact force (N) and probe orientation (tilt, roll, pitch in degrees) against recording time."""

    cursor_dragged = Signal(float)  # recording time (s) the user dragged a cursor line to
    window_wanted = Signal(float, float)  # read the samples between these times (s)

    def __init__(self, parent=None, window_s: float = DEFAULT_WINDOW_S):
        super().__init__(parent)
        self.setBackground("w")
        self.window_s = float(window_s)
        self._loaded: tuple[float, float] | None = None
        self._asked: tuple[float, float] | None = None
        self._duration = 0.0
        self._moving = False
        self.force = self.addPlot(row=0, col=0)
        self.pose = self.addPlot(row=1, col=0)
        self.pose.setXLink(self.force)
        self.curves: dict[str, list[pg.PlotDataItem]] = {}
        self.lines = []
        self.marker_lines: list[tuple[pg.PlotItem, pg.InfiniteLine]] = []
        self.setMinimumHeight(2 * MIN_PLOT_HEIGHT + TITLES_HEIGHT)
        self.setToolTip(f"force in the probe frame; pose angles: {POSE_CONVENTION}")
        for plot, name, title, axis, curves in (
            (self.force, "ft", _title("Force", FORCE_CURVES, "N"), "force (N)", FORCE_CURVES),
            (self.pose, "imu", _title("Pose", POSE_CURVES, "°"), "angle (°)", POSE_CURVES),
        ):
            plot.setTitle(title, size="9pt")
            plot.titleLabel.setMinimumWidth(0)
            plot.setLabel("left", axis)
            plot.getAxis("left").setWidth(AXIS_WIDTH)
            plot.setMenuEnabled(False)
            plot.hideButtons()
            plot.setMouseEnabled(x=True, y=False)
            plot.setClipToView(True)
            plot.setDownsampling(auto=True, mode="peak")
            plot.disableAutoRange()  # y is fitted by _fit_y (see the module doc)
            for axis in ("left", "bottom"):
                plot.getAxis(axis).setPen(AXIS_PEN)
                plot.getAxis(axis).setTextPen(AXIS_PEN)
                # Seconds stay seconds: a short recording's axis never reads "time (s) (x0.001)" in ms.
                plot.getAxis(axis).enableAutoSIPrefix(False)
            self.curves[name] = [plot.plot(pen=pg.mkPen(colour, width=1.3), antialias=True) for _, colour in curves]
            for curve in self.curves[name]:
                # Moving the cursor line repaints the strip under it; without a cache every
                # curve would be stroked again in full at every step (13 ms measured). Cached,
                # antialiasing costs only when the page or the data change.
                curve.curve.setCacheMode(QGraphicsItem.CacheMode.DeviceCoordinateCache)
            line = pg.InfiniteLine(pos=0.0, angle=90, movable=True, pen=pg.mkPen("#111111", width=1.5),
                                   hoverPen=pg.mkPen("#1565c0", width=3))
            line.sigDragged.connect(self._dragged)
            plot.addItem(line, ignoreBounds=True)
            self.lines.append(line)
        self.force.getAxis("bottom").setStyle(showValues=False)
        self.pose.setLabel("bottom", "time (s)")
        self.force.getViewBox().sigXRangeChanged.connect(self._range_changed)
        # In the view box's own pixels: the top-left corner of the force plot, whole.
        self.notice = pg.TextItem("", color="#a00000", anchor=(0, 0))
        self.notice.setParentItem(self.force.vb)

    # -- the tab's side -------------------------------------------------------------------
    def reset(self, duration_s: float, missing: list[str]) -> None:
        """A new recording: clear the curves, set the limits, say which streams it lacks."""
        self._loaded = self._asked = None
        self._duration = max(float(duration_s), 1e-3)
        for curves in self.curves.values():
            for curve in curves:
                curve.setData([], [])
        for plot in (self.force, self.pose):
            plot.setLimits(xMin=-0.5, xMax=self._duration + 0.5)
        self.notice.setText("no " + " or ".join(missing) + " stream in this recording" if missing else "")
        self.notice.setPos(8, 4)
        self.force.setXRange(0.0, min(self.window_s, self._duration), padding=0)
        self._range_changed(None, self.visible_range())

    def set_markers(self, markers) -> None:
        """Markers set while recording: ``(t_s, text)`` each, a labelled dashed line in both plots."""
        for plot, line in self.marker_lines:
            plot.removeItem(line)
        self.marker_lines = []
        pen = pg.mkPen(MARKER_COLOUR, width=1.2, style=Qt.PenStyle.DashLine)
        for t, text in markers:
            for k, plot in enumerate((self.force, self.pose)):
                line = pg.InfiniteLine(pos=float(t), angle=90, movable=False, pen=pen,
                                       label=text if k == 0 else None,
                                       labelOpts={"position": 0.97, "color": MARKER_COLOUR, "anchors": [(0, 0), (0, 0)]})
                plot.addItem(line, ignoreBounds=True)
                self.marker_lines.append((plot, line))

    def set_cursor(self, t: float) -> None:
        """Move the cursor lines; page the view when the cursor leaves it."""
        self._moving = True
        try:
            for line in self.lines:
                line.setValue(t)
        finally:
            self._moving = False
        x0, x1 = self.force.getViewBox().viewRange()[0]
        width = max(x1 - x0, 1e-3)
        if not x0 <= t <= x1:
            # Page rather than scroll: a plot that slides under the eye at every step
            # is hard to read, and redrawing it at every step would cost latency.
            start = min(max(t - 0.1 * width, -0.5), max(self._duration + 0.5 - width, -0.5))
            self.force.setXRange(start, start + width, padding=0)

    def set_window(self, window: SignalWindow) -> None:
        """Samples read by the worker arrive: draw them."""
        for name, curves in self.curves.items():
            t, values = window.streams.get(name, (np.empty(0), np.empty((0, len(curves)))))
            for k, curve in enumerate(curves):
                curve.setData(t, values[:, k] if len(t) else [])
        self._loaded = (window.t0, window.t1)
        self._asked = None
        self._fit_y()

    def visible_range(self) -> tuple[float, float]:
        x0, x1 = self.force.getViewBox().viewRange()[0]
        return float(x0), float(x1)

    def loaded_range(self) -> tuple[float, float] | None:
        return self._loaded

    # -- internals -----------------------------------------------------------------------
    def _fit_y(self) -> None:
        """Fit each plot's y range to its samples inside the visible x range (2 % margin)."""
        x0, x1 = self.visible_range()
        for plot, name in ((self.force, "ft"), (self.pose, "imu")):
            lo, hi = np.inf, -np.inf
            for curve in self.curves[name]:
                t, y = curve.getOriginalDataset()
                if t is None or len(t) == 0:
                    continue
                i, j = np.searchsorted(t, (x0, x1))
                # one sample beyond each edge: the line drawn to it crosses the view too
                seen = y[max(i - 1, 0):min(j + 1, len(y))]
                seen = seen[np.isfinite(seen)]
                if seen.size:
                    lo, hi = min(lo, float(seen.min())), max(hi, float(seen.max()))
            if not np.isfinite(lo):
                continue
            pad = max(hi - lo, 1e-6) * 0.02
            plot.setYRange(lo - pad, hi + pad, padding=0)

    def _range_changed(self, _vb, rng) -> None:
        self._fit_y()
        x0, x1 = max(rng[0], 0.0), min(rng[1], self._duration)
        covered = self._loaded is not None and self._loaded[0] <= x0 and x1 <= self._loaded[1]
        if covered:
            return
        margin = (x1 - x0) / 2
        want = (max(x0 - margin, 0.0), min(x1 + margin, self._duration))
        if self._asked == want:
            return
        self._asked = want
        self.window_wanted.emit(*want)

    def _dragged(self, line) -> None:
        if not self._moving:
            self.cursor_dragged.emit(float(line.value()))
