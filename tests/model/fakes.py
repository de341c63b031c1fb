"""Tiny real recordings (RecordingWriter) with a learnable good/bad truth, for fast model tests.

Quality depends on the image (a bright target near the centre), the pose (tilt) and
the force (Fz), like the phantom, so a model has something to learn; the truth goes
under /sim/video/label as the phantom's does.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from usdemo.recording import RecordingWriter

FRAME_PERIOD_NS = 33_333_333


def synthetic_scan(n_frames: int, shape=(40, 48), seed: int = 0, good=None, blind: bool = False):
    """``blind``: the images carry no information (every frame the same kind of noise with
    the target at a random place): good and bad differ only in pose and force."""
    rng = np.random.default_rng(seed)
    good = rng.random(n_frames) < 0.45 if good is None else np.asarray(good, dtype=bool)
    h, w = shape
    yy, xx = np.mgrid[0:h, 0:w]
    frames = rng.integers(0, 40, size=(n_frames, h, w, 3)).astype(np.float64)
    for i in range(n_frames):
        cy, cx = (h / 2, w / 2) if good[i] and not blind else (rng.uniform(0, h), rng.uniform(0, w / 4))
        frames[i] += (np.exp(-((yy - cy) ** 2 + (xx - cx) ** 2) / 30.0) * 200)[..., None]
    frames = np.clip(frames, 0, 255).astype(np.uint8)
    tilt = np.where(good, 0.05, 0.4) + rng.normal(0, 0.03, n_frames)
    quat = np.stack([np.cos(tilt / 2), np.sin(tilt / 2), np.zeros(n_frames), np.zeros(n_frames)], 1)
    wrench = rng.normal(0, 0.2, (n_frames, 6))
    wrench[:, 2] = np.where(good, 8.0, 3.0) + rng.normal(0, 0.5, n_frames)
    return frames, quat.astype(np.float32), wrench.astype(np.float32), good.astype(np.uint8)


def write_recording(path: Path, subject: str, n_frames: int = 40, shape=(40, 48), seed: int = 0,
                    imu_gap: tuple[int, int] | None = None, blind: bool = False) -> Path:
    """``imu_gap=(a, b)``: no IMU samples while frames a..b-1 were taken (those frames
    have no valid pose, as with an IMU unplugged for a moment)."""
    frames, quat, wrench, label = synthetic_scan(n_frames, shape, seed, blind=blind)
    t_video = np.arange(n_frames, dtype=np.int64) * FRAME_PERIOD_NS + 10_000_000
    # Pose and force at 200 Hz from before the first frame to after the last, held
    # piecewise constant per frame (what the frame saw), in both quaternion signs.
    t_sensor = np.arange(0, t_video[-1] + 20_000_000, 5_000_000, dtype=np.int64)
    which = np.clip(np.searchsorted(t_video, t_sensor, side="right") - 1, 0, n_frames - 1)
    sensor_quat = quat[which].copy()
    sensor_quat[::2] *= -1.0
    imu_keep = np.ones(len(t_sensor), bool)
    if imu_gap is not None:
        imu_keep = (t_sensor < t_video[imu_gap[0]] - 5_000_000) | (t_sensor > t_video[imu_gap[1] - 1] + 5_000_000)
    with RecordingWriter(path, subject=subject, frame_shape=shape, sim=True) as writer:
        writer.append("video", frames, t_video, true_t_ns=t_video)
        writer.append("imu", sensor_quat[imu_keep], t_sensor[imu_keep], true_t_ns=t_sensor[imu_keep])
        writer.append("ft", wrench[which], t_sensor, true_t_ns=t_sensor)
        writer.write_frame_truth(q_star=label.astype(np.float32), label=label,
                                 offset_mm=np.zeros((n_frames, 2), np.float32))
    return path


def write_study(folder: Path, subjects=("s1", "s2", "s3"), n_frames: int = 40, shape=(40, 48),
                blind: bool = False) -> list[str]:
    folder.mkdir(parents=True, exist_ok=True)
    paths = []
    for k, subject in enumerate(subjects):
        paths.append(str(write_recording(folder / f"{subject}.h5", subject, n_frames, shape, seed=k,
                                         imu_gap=(n_frames - 10, n_frames - 6), blind=blind)))
    return paths
