"""Temporal calibration on the simulated rig: a known injected video latency is found."""

from __future__ import annotations

import numpy as np
import pytest

from usdemo.acquire.recorder import Recorder
from usdemo.rig import build_rig, simulated_config
from usdemo.acquire.temporal import calibrate_recording, estimate_lag, write_lag_to_rig
from usdemo.acquire.rig import load_rig
from usdemo.errors import RecordingError


def test_estimate_lag_on_synthetic_signals():
    t_pose = np.arange(0, 20e9, 5e6)  # 200 Hz
    t_video = np.arange(0, 20e9, 33.3e6)  # 30 Hz
    lag = 0.0473
    pose = np.sin(2 * np.pi * 0.9 * t_pose * 1e-9) + 0.3 * np.sin(2 * np.pi * 2.1 * t_pose * 1e-9)
    image = -3.0 * (np.sin(2 * np.pi * 0.9 * (t_video * 1e-9 - lag)) + 0.3 * np.sin(2 * np.pi * 2.1 * (t_video * 1e-9 - lag)))
    est, corr, _, period = estimate_lag(t_video, image, t_pose, pose)
    assert est == pytest.approx(lag, abs=1e-3)
    assert corr > 0.99
    assert period == pytest.approx(1 / 0.9, rel=0.05)


@pytest.mark.parametrize("latency_ms", [40.0])
def test_calibration_finds_injected_video_latency(tmp_path, latency_ms):
    cfg = simulated_config(video_size=(160, 120), video_fps=30.0, motion="periodic")
    cfg.devices["video"]["latency_ms"] = latency_ms
    path = tmp_path / "rock.h5"
    with build_rig(cfg) as rig:
        rec = Recorder(path, rig.devices, subject="SIM-01", truth=rig.truth, preroll_s=1.0)
        for _ in rec.run(duration_s=10.0):
            pass
    est = calibrate_recording(path)
    # ANCHORS: PLUS reports +-3 ms; usdemo must do at least as well
    assert est.lag_ms == pytest.approx(latency_ms, abs=3.0), est.summary()
    assert est.correlation > 0.8


def test_still_probe_is_refused(tmp_path):
    from usdemo.recording import RecordingWriter

    path = tmp_path / "still.h5"
    with RecordingWriter(path, subject="SIM-01", frame_shape=(48, 64)) as w:
        t = np.arange(120) * 33_333_333
        w.append("video", np.full((120, 48, 64, 3), 80, np.uint8), t)
        ti = np.arange(800) * 5_000_000
        w.append("imu", np.tile(np.array([1, 0, 0, 0], np.float32), (800, 1)), ti)
        w.append("ft", np.zeros((800, 6), np.float32), ti)
    with pytest.raises(RecordingError, match="hardly moved"):
        calibrate_recording(path)


def test_write_lag_to_rig_keeps_the_rest(tmp_path):
    rig = tmp_path / "rig.toml"
    rig.write_text('[rig]\nname = "bench"\n\n[imu]\ndriver = "sim"\n# keep me\n', encoding="utf-8")
    write_lag_to_rig(rig, 12.345)
    cfg = load_rig(rig)
    assert cfg.calibration["video_lag_ms"] == pytest.approx(12.35)
    assert "# keep me" in rig.read_text()
    write_lag_to_rig(rig, -3.0)
    assert load_rig(rig).calibration["video_lag_ms"] == -3.0
    assert rig.read_text().count("video_lag_ms") == 1
