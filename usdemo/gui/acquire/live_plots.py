"""The last ten seconds of contact force, torque and probe pose, redrawn by the tab's timer.

pyqtgraph the fast way (STYLE.md point 5): every plot and curve is made once and fed
whole numpy arrays from the acquisition's ring buffers; nothing is drawn per sample. The
x axis is seconds before now, so a stream that stops is seen sliding off to the left.

Peak downsampling is done here, once for all channels of a stream (:func:`peak_decimate`),
rather than per curve by pyqtgraph: at 1000 Hz x 10 s x 6 curves pyqtgraph's per-curve
pass was most of the GUI thread's time, and that thread shares the CPU (and the GIL)
with the device readers. The bins sit on a fixed time grid so peaks do not shimmer as
the window slides.
"""

from __future__ import annotations

import time

import numpy as np
import pyqtgraph as pg

from usdemo.gui.palette import ANGLE_COLOURS, FORCE_COLOURS, QUAT_COLOURS, TORQUE_COLOURS
from usdemo.quaternion import ANGLE_NAMES, pose_angles

WINDOW_S = 10.0
PLOT_BINS = 600  # min/max pairs across the window: more than the plot's width in pixels


def peak_decimate(t_ns: np.ndarray, y: np.ndarray, bin_ns: int) -> tuple[np.ndarray, np.ndarray]:
    """Each ``bin_ns`` time bin's min and max (all channels at once), as (t, y) pairs.

    Streams with fewer than two samples a bin are returned as they are.
    """
    if len(t_ns) == 0 or len(t_ns) < 4 * (int(t_ns[-1] - t_ns[0]) // bin_ns + 1):
        return t_ns, y
    keys = t_ns // bin_ns
    starts = np.flatnonzero(np.r_[True, keys[1:] != keys[:-1]])
    lo = np.minimum.reduceat(y, starts, axis=0)
    hi = np.maximum.reduceat(y, starts, axis=0)
    t0 = keys[starts] * bin_ns
    t = np.repeat(t0, 2)
    t[1::2] += bin_ns // 2
    out = np.empty((2 * len(starts),) + y.shape[1:], dtype=y.dtype)
    out[0::2], out[1::2] = lo, hi
    return t, out


class _Trace:
    """One plot with its curves and a title that carries the newest values."""

    def __init__(self, plot: pg.PlotItem, title: str, unit: str, names, colours, y_range=None, gaps=False):
        self.plot, self.title, self.unit, self.names, self.colours = plot, title, unit, names, colours
        plot.showGrid(x=True, y=True, alpha=0.25)
        plot.setMenuEnabled(False)
        plot.setMouseEnabled(x=False, y=False)
        plot.hideButtons()
        plot.setXRange(-WINDOW_S, 0.0, padding=0)
        plot.getAxis("left").setWidth(48)
        if y_range is not None:
            plot.setYRange(*y_range, padding=0.02)
        else:
            plot.enableAutoRange(axis="y")
        self.curves = []
        for colour in colours:
            # PlotCurveItem, not plot(): the PlotDataItem wrapper's per-call dataset handling cost
            # more than the drawing. 1 px lines take Qt's fast path; wider ones cost 3x.
            # gaps: the data may hold NaN (a quaternion the angles could not be computed from)
            curve = pg.PlotCurveItem(pen=pg.mkPen(colour, width=1), skipFiniteCheck=not gaps,
                                     connect="finite" if gaps else "all")
            plot.addItem(curve)
            self.curves.append(curve)
        self.show_values(None)

    def set_data(self, x: np.ndarray, y: np.ndarray) -> None:
        for i, curve in enumerate(self.curves):
            curve.setData(x, y[:, i])

    def clear(self) -> None:
        for curve in self.curves:
            curve.setData([], [])

    def show_values(self, values) -> None:
        parts = [f"<b>{self.title}</b> <span style='color:#555'>({self.unit})</span>"]
        for i, (name, colour) in enumerate(zip(self.names, self.colours)):
            v = "" if values is None or not np.isfinite(values[i]) else f" {values[i]:+.2f}"
            parts.append(f"<span style='color:{colour}'><b>{name}</b>{v}</span>")
        self.plot.setTitle("&nbsp;&nbsp;".join(parts), size="9pt")
        # A long title must not widen the plot past its view (the right edge, "now", would be cut).
        self.plot.titleLabel.setMinimumWidth(0)


class LivePlots(pg.GraphicsLayoutWidget):
    """Force, torque, quaternion and the pose angles (usdemo.quaternion), stacked on one shared time axis."""

    def __init__(self, parent=None):
        super().__init__(parent)
        self.setBackground("w")
        self.ci.setContentsMargins(2, 2, 8, 2)
        self.ci.setSpacing(2)
        spec = [
            ("force", "Force", "N", ("Fx", "Fy", "Fz"), FORCE_COLOURS, None, False),
            ("torque", "Torque", "N·m", ("Tx", "Ty", "Tz"), TORQUE_COLOURS, None, False),
            ("quat", "Pose", "quaternion", ("w", "x", "y", "z"), QUAT_COLOURS, (-1.0, 1.0), False),
            ("angles", "Angles", "deg", ANGLE_NAMES, ANGLE_COLOURS, None, True),
        ]
        self.traces: dict[str, _Trace] = {}
        first = None
        for row, (key, title, unit, names, colours, y_range, gaps) in enumerate(spec):
            plot = self.addPlot(row=row, col=0)
            if first is None:
                first = plot
            else:
                plot.setXLink(first)
            plot.getAxis("bottom").setStyle(showValues=row == len(spec) - 1)
            self.traces[key] = _Trace(plot, title, unit, names, colours, y_range, gaps)
        self.traces["angles"].plot.setLabel("bottom", "seconds before now")
        self._newest: dict[str, np.ndarray] = {}

    def update_from(self, session, now_ns: int | None = None) -> None:
        """Redraw from the session's ring buffers (the F/T and IMU previews)."""
        now_ns = time.monotonic_ns() if now_ns is None else now_ns
        bin_ns = int(WINDOW_S * 1e9) // PLOT_BINS
        ft = session.preview("ft")
        if ft is not None and len(ft[0]):
            t, y = peak_decimate(ft[0], ft[1], bin_ns)
            x = (t - now_ns) * 1e-9
            self.traces["force"].set_data(x, y[:, :3])
            self.traces["torque"].set_data(x, y[:, 3:6])
            self._newest["force"], self._newest["torque"] = ft[1][-1, :3], ft[1][-1, 3:6]
        else:
            self._clear("force", "torque")
        imu = session.preview("imu")
        if imu is not None and len(imu[0]):
            x = (imu[0] - now_ns) * 1e-9
            angles = pose_angles(imu[1])
            self.traces["quat"].set_data(x, imu[1])
            self.traces["angles"].set_data(x, angles)
            self._newest["quat"], self._newest["angles"] = imu[1][-1], angles[-1]
        else:
            self._clear("quat", "angles")

    def _clear(self, *keys) -> None:
        for key in keys:
            if key in self._newest:
                del self._newest[key]
                self.traces[key].clear()

    def show_values(self) -> None:
        """Refresh the numbers in the titles (slower than the curves: text layout is costly)."""
        for key, trace in self.traces.items():
            trace.show_values(self._newest.get(key))
