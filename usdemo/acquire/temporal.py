"""Temporal calibration: the constant lag between the video and the pose stream.

A clock fit maps every device clock onto the host clock, but a constant latency (the
ultrasound machine's processing, the capture card's buffering) is invisible to it: the
frame showing the probe at time T is stamped T + lag. PLUS's method measures the lag
from a recording of a periodic probe motion: a 1-d motion signal from the images is
cross-correlated with a 1-d motion signal from the pose, and the shift that best aligns
them is the lag. usdemo does the same, with sub-sample peak interpolation:

- image signal: the score of the principal component of the frame sequence that follows
  the motion (static content removed; no feature tracking, so any anatomy works);
- pose signal: the rotation angle about the axis the probe was rocked about (the
  principal axis of the rotation vectors relative to the mean orientation);
- both resampled on one uniform 1 kHz grid, normalized, cross-correlated over
  +- ``max_lag_s``; the peak of |correlation| (the image may move either way for a
  given tilt) is refined by a parabola through its neighbours.

The result goes into the rig file's ``[calibration] video_lag_ms``; the recorder then
subtracts it from every frame's time.

The force sensor has a constant latency of its own (its filter, the Net F/T box's
buffering) that no clock fit sees either. :func:`calibrate_ft_recording` measures the
F/T-vs-pose lag the same way: with the probe rocked while pressing, the torque (and the
lateral force) follow the tilt, so the F/T channel that correlates best with the
rocking angle is cross-correlated with it; the result goes into ``ft_lag_ms``.
"""

from __future__ import annotations

import dataclasses

import cv2
import numpy as np
from scipy.spatial.transform import Rotation

from usdemo.errors import RecordingError

GRID_HZ = 1000.0


@dataclasses.dataclass
class LagEstimate:
    lag_ms: float  # video timestamps are this much later than the pose of the same instant
    correlation: float  # |normalized correlation| at the peak: near 1 for a clean periodic motion
    uncertainty_ms: float  # standard error from 4 disjoint segments (nan when the recording is too short)
    frames: int
    poses: int
    motion_deg: float  # peak-to-peak rocking amplitude seen in the pose
    period_s: float  # dominant period of the pose signal

    def summary(self) -> str:
        return (f"video lag {self.lag_ms:+.2f} ms (+-{self.uncertainty_ms:.2f} ms, correlation {self.correlation:.3f}; "
                f"{self.frames} frames, {self.poses} poses, rocking {self.motion_deg:.1f} deg peak-to-peak, "
                f"period {self.period_s:.2f} s)")


def image_motion(frames: np.ndarray, components: int = 3) -> np.ndarray:
    """The dominant 1-d motion signals of an image sequence: its first principal components.

    Frames are reduced to 64x48 grey (speckle averages out), the mean frame is removed
    (static content: the sector mask, the skin line, text overlays), and the scores of
    the first ``components`` principal components over time are returned, shape
    (components, N). For a periodic rocking the motion dominates the change between
    frames, so one of them follows it; :func:`calibrate_recording` keeps the one that
    correlates best with the pose. Unlike tracking a feature, this needs no knowledge of
    what the image shows.
    """
    small = np.stack([cv2.resize(f.mean(axis=2).astype(np.float32) if f.ndim == 3 else f.astype(np.float32),
                                 (64, 48), interpolation=cv2.INTER_AREA) for f in frames])
    x = small.reshape(len(small), -1)
    x = x - x.mean(axis=0)
    u, s, _ = np.linalg.svd(x, full_matrices=False)
    k = min(components, len(s))
    return (u[:, :k] * s[:k]).T


def pose_motion(quat_wxyz: np.ndarray) -> tuple[np.ndarray, float]:
    """Rotation angle (rad) about the principal rocking axis, and its peak-to-peak (deg)."""
    rot = Rotation.from_quat(quat_wxyz, scalar_first=True)
    mean = rot.mean()
    rv = (mean.inv() * rot).as_rotvec()
    rv_c = rv - rv.mean(axis=0)
    _, _, vt = np.linalg.svd(rv_c, full_matrices=False)
    angle = rv_c @ vt[0]
    return angle, float(np.degrees(np.ptp(angle)))


def _dominant_period(t: np.ndarray, x: np.ndarray) -> float:
    spec = np.abs(np.fft.rfft(x - x.mean()))
    freqs = np.fft.rfftfreq(len(x), d=t[1] - t[0])
    k = int(np.argmax(spec[1:]) + 1)
    return 1.0 / freqs[k] if freqs[k] > 0 else float("inf")


def estimate_lag(t_video_ns: np.ndarray, image_signal: np.ndarray, t_pose_ns: np.ndarray, pose_signal: np.ndarray,
                 max_lag_s: float = 0.4) -> tuple[float, float, float, float]:
    """Lag (s) of the image signal behind the pose signal; returns (lag, corr, halfwidth, period)."""
    t0 = max(t_video_ns[0], t_pose_ns[0])
    t1 = min(t_video_ns[-1], t_pose_ns[-1])
    if (t1 - t0) * 1e-9 < 4 * max_lag_s:
        raise RecordingError("the video and pose streams overlap too briefly to calibrate: record at least 10 s of rocking")
    grid = np.arange(t0, t1, 1e9 / GRID_HZ)
    a = np.interp(grid, t_video_ns, image_signal)
    b = np.interp(grid, t_pose_ns, pose_signal)
    a = (a - a.mean()) / (a.std() + 1e-12)
    b = (b - b.mean()) / (b.std() + 1e-12)
    n = len(grid)
    max_k = int(max_lag_s * GRID_HZ)
    lags = np.arange(-max_k, max_k + 1)
    # corr[k] = mean(a[t] * b[t - k]): the image at t matches the pose at t - lag
    corr = np.array([np.dot(a[max(k, 0): n + min(k, 0)], b[max(-k, 0): n - max(k, 0)]) / (n - abs(k)) for k in lags])
    mag = np.abs(corr)
    i = int(np.argmax(mag))
    frac = 0.0
    if 0 < i < len(mag) - 1:
        y0, y1, y2 = mag[i - 1], mag[i], mag[i + 1]
        denom = y0 - 2 * y1 + y2
        frac = 0.5 * (y0 - y2) / denom if denom != 0 else 0.0
    lag_s = (lags[i] + frac) / GRID_HZ
    above = np.flatnonzero(mag >= 0.99 * mag[i])
    halfwidth = (above.max() - above.min()) / 2 / GRID_HZ
    return lag_s, float(mag[i]), float(halfwidth), _dominant_period(grid * 1e-9, b)


def calibrate_recording(path, max_lag_s: float = 0.4, max_frames: int = 3000) -> LagEstimate:
    """Estimate the video-vs-pose lag from a recording of a periodic probe motion."""
    from usdemo.recording import Recording

    with Recording.open(path) as rec:
        video, imu = rec.stream("video"), rec.stream("imu")
        n = rec.n_frames
        if n < 60:
            raise RecordingError(f"{path}: only {n} frames; record at least 10 s of periodic rocking to calibrate")
        idx = np.arange(min(n, max_frames))
        frames = rec.frames(idx)
        t_video = np.asarray(video.t_ns)[idx].astype(np.float64)
        quats = np.asarray(imu.values(), dtype=np.float64)
        t_pose = np.asarray(imu.t_ns, dtype=np.float64)
    ang, ptp_deg = pose_motion(quats)
    if ptp_deg < 1.0:
        raise RecordingError(f"{path}: the probe hardly moved ({ptp_deg:.2f} deg); rock it by 5-15 deg at about 1 Hz and record again")
    signals = image_motion(frames)
    fits = [estimate_lag(t_video, sig, t_pose, ang, max_lag_s=max_lag_s) for sig in signals]
    best = int(np.argmax([f[1] for f in fits]))
    lag_s, corr, _halfwidth, period = fits[best]
    if corr < 0.5:
        raise RecordingError(f"{path}: image and pose motion do not match (correlation {corr:.2f}); record a steady periodic rocking with the target in view")
    spread = _segment_spread(t_video, signals[best], t_pose, ang, max_lag_s, period)
    return LagEstimate(lag_s * 1e3, corr, spread * 1e3, len(idx), len(t_pose), ptp_deg, period)


def calibrate_ft_recording(path, max_lag_s: float = 0.4) -> LagEstimate:
    """Estimate the F/T-vs-pose lag from a recording of the probe rocked while pressing.

    ``frames`` of the result counts F/T samples. Raises RecordingError when the
    recording cannot show a lag (no rocking, or no F/T channel that follows it).
    """
    from usdemo.recording import Recording

    with Recording.open(path) as rec:
        if "ft" not in rec.streams or "imu" not in rec.streams:
            raise RecordingError(f"{path}: F/T-vs-pose calibration needs both an 'ft' and an 'imu' stream")
        ft, imu = rec.stream("ft"), rec.stream("imu")
        wrench = np.asarray(ft.values(), dtype=np.float64)
        t_ft = np.asarray(ft.t_ns, dtype=np.float64)
        quats = np.asarray(imu.values(), dtype=np.float64)
        t_pose = np.asarray(imu.t_ns, dtype=np.float64)
    if len(t_ft) < 1000 or len(t_pose) < 200:
        raise RecordingError(f"{path}: too short to calibrate ({len(t_ft)} F/T and {len(t_pose)} pose samples); "
                             "record at least 10 s of rocking while pressing")
    ang, ptp_deg = pose_motion(quats)
    if ptp_deg < 1.0:
        raise RecordingError(f"{path}: the probe hardly moved ({ptp_deg:.2f} deg); rock it by 5-15 deg at about 1 Hz "
                             "while pressing, and record again")
    channels = [wrench[:, k] for k in range(wrench.shape[1]) if np.ptp(wrench[:, k]) > 0]
    if not channels:
        raise RecordingError(f"{path}: every F/T channel is constant: is the sensor connected?")
    fits = [estimate_lag(t_ft, c, t_pose, ang, max_lag_s=max_lag_s) for c in channels]
    best = int(np.argmax([f[1] for f in fits]))
    lag_s, corr, _halfwidth, period = fits[best]
    if corr < 0.5:
        raise RecordingError(f"{path}: no F/T channel follows the rocking (best correlation {corr:.2f}); "
                             "press while rocking the probe so the torque changes with the tilt")
    spread = _segment_spread(t_ft, channels[best], t_pose, ang, max_lag_s, period)
    return LagEstimate(lag_s * 1e3, corr, spread * 1e3, len(t_ft), len(t_pose), ptp_deg, period)


def _segment_spread(t_video, sig, t_pose, ang, max_lag_s, period, segments: int = 4) -> float:
    """Standard error of the lag from disjoint segments of the recording (nan if too short)."""
    edges = np.linspace(t_video[0], t_video[-1], segments + 1)
    lags = []
    for lo, hi in zip(edges[:-1], edges[1:]):
        v = (t_video >= lo) & (t_video <= hi)
        p = (t_pose >= lo - max_lag_s * 1e9) & (t_pose <= hi + max_lag_s * 1e9)
        if (hi - lo) * 1e-9 < max(2 * period, 4 * max_lag_s) or v.sum() < 10:
            return float("nan")
        lags.append(estimate_lag(t_video[v], sig[v], t_pose[p], ang[p], max_lag_s=max_lag_s)[0])
    return float(np.std(lags, ddof=1) / np.sqrt(len(lags)))


def write_lag_to_rig(rig_path, lag_ms: float, key: str = "video_lag_ms") -> None:
    """Set ``[calibration] <key>`` (video_lag_ms, ft_lag_ms) in a rig file, keeping everything else as written."""
    from pathlib import Path

    path = Path(rig_path)
    text = path.read_text(encoding="utf-8")
    lines = text.splitlines()
    value = f"{key} = {lag_ms:.2f}"
    out, in_cal, done = [], False, False
    for line in lines:
        stripped = line.strip()
        if stripped.startswith("["):
            if in_cal and not done:
                out.append(value)
                done = True
            in_cal = stripped == "[calibration]"
        elif in_cal and stripped.split("=")[0].strip() == key:
            if not done:
                out.append(value)
                done = True
            continue
        out.append(line)
    if in_cal and not done:
        out.append(value)
        done = True
    if not done:
        out += ["", "[calibration]", value]
    path.write_text("\n".join(out) + "\n", encoding="utf-8")
