"""Windows of the plotted samples (force, pose) between two recording times.

Read by the frame cache's worker (:mod:`usdemo.recording.frame_cache`) and by the decoder
helper process (:mod:`usdemo.recording.decoder`); it sits below both, so neither needs
the other to read a window.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from usdemo.errors import UsdemoError
from usdemo.quaternion import pose_angles

# A window of samples is thinned to about this many per stream (a zoomed-out view of
# an hour of 1 kHz force would otherwise read 86 MB to draw a thousand pixels).
MAX_WINDOW_SAMPLES = 20_000
PLOT_STREAMS = ("ft", "imu")
READ_ERRORS = (UsdemoError, OSError, ValueError, IndexError)


@dataclass
class SignalWindow:
    """Samples of the plotted streams between two recording times (seconds)."""

    t0: float
    t1: float
    streams: dict[str, tuple[np.ndarray, np.ndarray]] = field(default_factory=dict)  # name -> (t_s, values)


class WindowReader:
    """Reads the force and pose samples between two times, pose as degrees from the mean."""

    def __init__(self, recording):
        self._rec = recording

    def read(self, t0: float, t1: float) -> tuple[SignalWindow, list[str]]:
        out, errors = SignalWindow(t0, t1), []
        for name in PLOT_STREAMS:
            if name not in self._rec.streams:
                continue
            try:
                stream = self._rec.stream(name)
                t_ns = stream.t_ns
                i0, i1 = np.searchsorted(t_ns, [int(t0 * 1e9), int(t1 * 1e9)])
                i0, i1 = max(int(i0) - 1, 0), min(int(i1) + 1, len(t_ns))
                if i1 <= i0:
                    continue
                step = max(1, math.ceil((i1 - i0) / MAX_WINDOW_SAMPLES))
                values = np.asarray(stream.data[i0:i1:step], dtype=np.float64)
                if name == "imu":
                    values = self._pose_degrees(stream, values)
                out.streams[name] = (t_ns[i0:i1:step] * 1e-9, values)
            except READ_ERRORS as exc:
                errors.append(f"the {name} stream cannot be read ({exc})")
        return out, errors

    def _pose_degrees(self, stream, quat: np.ndarray) -> np.ndarray:
        """Orientation as tilt, roll, pitch in degrees: the angles the Acquire tab shows live
        (usdemo.quaternion.pose_angles), so the same probe reads the same in both tabs."""
        return pose_angles(quat)
