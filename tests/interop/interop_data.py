"""Small recordings for the interop tests (a second of data, tiny frames)."""

import numpy as np
from scipy.spatial.transform import Rotation

from usdemo.recording import RecordingWriter
FRAME_SHAPE = (24, 32)
T0_UTC_NS = 1_700_000_000_000_000_000


def make_streams(seconds: float = 1.0, seed: int = 0) -> dict:
    rng = np.random.default_rng(seed)
    out = {}
    for name, rate in (("video", 30.0), ("imu", 100.0), ("ft", 250.0)):
        n = int(seconds * rate)
        out[name] = {"t_ns": (np.arange(n) * 1e9 / rate + rng.uniform(0, 2e5, n)).astype(np.int64) + 3_000_000}
    out["video"]["data"] = rng.integers(0, 256, (len(out["video"]["t_ns"]),) + FRAME_SHAPE + (3,), dtype=np.uint8)
    t = out["imu"]["t_ns"] * 1e-9
    out["imu"]["data"] = Rotation.from_rotvec(np.c_[0.5 * np.sin(t), 0.3 * t, 0.1 + 0 * t]).as_quat(scalar_first=True).astype(np.float32)
    t = out["ft"]["t_ns"] * 1e-9
    out["ft"]["data"] = np.c_[np.sin(t), np.cos(t), 5 + t, 0.1 * t, -0.1 * t, 0 * t].astype(np.float32)
    return out


def write_recording(path, data: dict, streams=("video", "imu", "ft")) -> None:
    specs = {name: {"nominal_rate_hz": {"video": 30.0, "imu": 100.0, "ft": 250.0}[name]} for name in streams}
    with RecordingWriter(path, subject="S07", frame_shape=FRAME_SHAPE, streams=specs, t0_utc_ns=T0_UTC_NS) as w:
        w.event(0, "start", "recording started")
        for name in streams:
            w.append(name, data[name]["data"], data[name]["t_ns"])
