"""Write a recording straight from the phantom (``usdemo simulate``).

No devices are involved: the simulated sonographer's demonstration is sampled at each
stream's own rate on independent time grids, as real sensors would, with realistic sensor
noise, and the ground truth of every frame (q*, the true label, the unreported probe
offset) goes under ``/sim/``. Writing it is a job (usdemo.jobs): the CLI shows a bar, the
GUI runs it in a worker, either may stop it.
"""

from __future__ import annotations

import dataclasses
import json
import time
from pathlib import Path

import numpy as np
from scipy.spatial.transform import Rotation

from usdemo import __version__
from usdemo.jobs import Job, Progress, should_stop

# Sensor noise of the paper's rig: an ICM-20948 DMP quaternion is good to a few tenths of
# a degree; an ATI Gamma resolves about 1/40 N and 1/800 N*m.
IMU_NOISE_DEG = 0.3
FT_NOISE_N = 0.025
FT_NOISE_NM = 0.00125
CHUNK_S = 1.0  # samples are produced and written a second at a time


@dataclasses.dataclass
class SimulateConfig:
    subject: int = 1
    seconds: float = 60.0
    seed: int = 0
    video_fps: float = 30.0
    imu_hz: float = 200.0
    ft_hz: float = 1000.0
    size: tuple[int, int] = (320, 240)  # (W, H)
    operator: str = "simulated sonographer"
    notes: str = ""
    compression: str = "default"
    noise: bool = True


def _grid(rate_hz: float, seconds: float, phase_s: float) -> np.ndarray:
    """Sample times of a stream running at ``rate_hz`` from ``phase_s`` until ``seconds``."""
    n = int(np.floor((seconds - phase_s) * rate_hz)) + 1
    return phase_s + np.arange(max(n, 0)) / rate_hz


def _noisy_quat(quat: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    rotvec = rng.normal(0.0, np.deg2rad(IMU_NOISE_DEG), size=(len(quat), 3))
    q = (Rotation.from_rotvec(rotvec) * Rotation.from_quat(quat, scalar_first=True)).as_quat(scalar_first=True)
    return q.astype(np.float32)


def simulate_recording(path: str | Path, cfg: SimulateConfig, stop=None) -> Job[Path]:
    """Write the recording (a job: Progress of frames written; returns the path).

    A stop request ends the scan early at a chunk boundary, leaving a valid, shorter file.
    """
    from usdemo.recording import RecordingWriter
    from usdemo.sim import Phantom, demonstrate, make_subject

    subject = make_subject(cfg.subject)
    demo = demonstrate(subject, cfg.seconds, seed=cfg.seed)
    phantom = Phantom(subject, seed=cfg.seed)
    rng = np.random.default_rng([cfg.seed, cfg.subject, 7])
    w, h = cfg.size

    # Independent clocks: each stream starts at its own phase, as free-running devices do.
    t_video = _grid(cfg.video_fps, cfg.seconds, 0.0)
    t_imu = _grid(cfg.imu_hz, cfg.seconds, rng.uniform(0, 1 / cfg.imu_hz))
    t_ft = _grid(cfg.ft_hz, cfg.seconds, rng.uniform(0, 1 / cfg.ft_hz))
    total = len(t_video)

    streams = {
        "video": {"nominal_rate_hz": cfg.video_fps, "source": "sim:phantom", "has_seq": True},
        "imu": {"nominal_rate_hz": cfg.imu_hz, "source": "sim:phantom", "has_seq": True},
        "ft": {"nominal_rate_hz": cfg.ft_hz, "source": "sim:phantom", "has_seq": True},
    }
    t0_mono = time.monotonic_ns()
    t0_utc = time.time_ns()
    with RecordingWriter(
        path,
        subject=subject.pseudonym,
        operator=cfg.operator,
        notes=cfg.notes,
        frame_shape=(h, w),
        streams=streams,
        sim=True,
        compression=cfg.compression,
        t0_monotonic_ns=t0_mono,
        t0_utc_ns=t0_utc,
    ) as writer:
        writer.set_sim_attrs(
            generator="usdemo simulate",
            software_version=__version__,
            subject=json.dumps(dataclasses.asdict(subject), default=_jsonable),
            seed=cfg.seed,
            sensor_noise=json.dumps({"imu_deg": IMU_NOISE_DEG if cfg.noise else 0.0,
                                     "ft_n": FT_NOISE_N if cfg.noise else 0.0,
                                     "ft_nm": FT_NOISE_NM if cfg.noise else 0.0}),
        )
        writer.event(0, "start", f"simulated scan of {subject.pseudonym}, seed {cfg.seed}")
        done, stopped = 0, False
        yield Progress("step", step=done, steps=total)  # the file exists from here on
        for start in np.arange(0.0, cfg.seconds + 1e-9, CHUNK_S):
            if should_stop(stop):
                stopped = True
                break
            end = start + CHUNK_S
            _write_pose_force(writer, demo, t_imu, t_ft, start, end, rng, cfg.noise)
            idx = np.flatnonzero((t_video >= start) & (t_video < end))
            if len(idx):
                _write_frames(writer, demo, phantom, t_video, idx, (h, w))
                done += len(idx)
                yield Progress("step", step=done, steps=total)
        end_s = float(t_video[done - 1]) if stopped and done else cfg.seconds
        writer.event(int(round(end_s * 1e9)), "stop", "stopped" if stopped else "end of simulated scan")
    path = Path(path)
    message = f"wrote {path} ({path.stat().st_size / 1e6:.1f} MB): subject {cfg.subject}, {cfg.seconds:g} s"
    if stopped:
        message = f"stopped: wrote {path} ({path.stat().st_size / 1e6:.1f} MB): subject {cfg.subject}, {end_s:.1f} s of {cfg.seconds:g} s"
    yield Progress("stopped" if stopped else "done", step=done, steps=total, message=message, result=path)
    return path


def _write_pose_force(writer, demo, t_imu, t_ft, start, stop, rng, noise):
    for name, times in (("imu", t_imu), ("ft", t_ft)):
        idx = np.flatnonzero((times >= start) & (times < stop))
        if not len(idx):
            continue
        state = demo.state_at(times[idx])
        if name == "imu":
            data = _noisy_quat(state.quat_wxyz, rng) if noise else state.quat_wxyz.astype(np.float32)
        else:
            data = state.wrench.astype(np.float64)
            if noise:
                data[:, :3] += rng.normal(0.0, FT_NOISE_N, size=(len(idx), 3))
                data[:, 3:] += rng.normal(0.0, FT_NOISE_NM, size=(len(idx), 3))
            data = data.astype(np.float32)
        t_ns = np.round(times[idx] * 1e9).astype(np.int64)
        writer.append(name, data, t_ns, seq=idx.astype(np.int64), true_t_ns=t_ns)


def _write_frames(writer, demo, phantom, t_video, idx, shape_hw):
    times = t_video[idx]
    state = demo.state_at(times)
    frames = np.stack([
        phantom.render(state.quat_wxyz[i], state.wrench[i], state.offset_mm[i], size=shape_hw, frame_index=int(k),
                       time_s=float(times[i]))
        for i, k in enumerate(idx)
    ])
    t_ns = np.round(times * 1e9).astype(np.int64)
    writer.append("video", frames, t_ns, seq=idx.astype(np.int64), true_t_ns=t_ns)
    q_star = np.asarray(phantom.quality(state.quat_wxyz, state.wrench, state.offset_mm), dtype=np.float32)
    label = np.asarray(phantom.label(state.quat_wxyz, state.wrench, state.offset_mm), dtype=np.uint8)
    writer.write_frame_truth(q_star=q_star, label=label, offset_mm=state.offset_mm.astype(np.float32))


def _jsonable(value):
    if isinstance(value, np.ndarray):
        return value.tolist()
    if isinstance(value, (np.floating, np.integer)):
        return value.item()
    raise TypeError(f"not JSON-serializable: {type(value).__name__}")
