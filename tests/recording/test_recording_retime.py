"""Offline re-timing: the clock fit over the whole session, from the stored raw device and receive times."""

import json

import h5py
import numpy as np
import pytest

from usdemo.acquire.clock import ClockMapper
from usdemo.cli import main
from usdemo.errors import RecordingError
from usdemo.recording import Recording, RecordingWriter
from usdemo.recording.retime import fit_envelope, retime

RATE = 200.0
WRAP = 2**32


def _imu_file(path, seconds=40.0, drift_ppm=100.0, seed=3, missing=(), lag_ms=None):
    """An IMU stream as a rig records it: u32 microsecond device clock (wrapping mid-way) with drift,
    0.1-8 ms random transport delay, live times from the recorder's own ClockMapper."""
    rng = np.random.default_rng(seed)
    n = int(seconds * RATE)
    true = (1_000_000_000 + np.arange(n) * 1e9 / RATE).astype(np.int64)  # recording clock, ns
    ticks = (WRAP - 10_000_000 + np.round(true * 1e-3 * (1 + drift_ppm * 1e-6))).astype(np.int64)  # wraps at 10 s
    raw = ticks % WRAP
    recv = true + (rng.uniform(0.1, 8.0, n) * 1e6).astype(np.int64)
    mapper = ClockMapper(1e6, wrap=WRAP)
    live = np.array([mapper.update(int(d), int(r)) for d, r in zip(raw, recv)], dtype=np.int64)
    device_t = raw.copy()
    device_t[list(missing)] = np.iinfo(np.int64).min
    live[list(missing)] = recv[list(missing)]
    lag_ns = int(round((lag_ms or 0.0) * 1e6))
    extra = {"temporal_calibration_ms": repr({"imu": lag_ms})} if lag_ms else {}
    spec = {"imu": {"nominal_rate_hz": RATE, "has_recv": True, "has_device_t": True, "has_seq": True,
                    "device_t_dtype": "int64", "attrs": {"device_clock": "us_u32", "device_clock_hz": 1e6,
                                                        "device_clock_wrap": WRAP}}}
    with RecordingWriter(path, subject="S1", frame_shape=None, streams=spec, sim=True, swmr=True,
                         t0_monotonic_ns=0, t0_utc_ns=0, extra_attrs=extra) as w:
        q = np.tile([1.0, 0, 0, 0], (n, 1)).astype(np.float32)
        for i in range(0, n, 50):
            sl = slice(i, i + 50)
            w.append("imu", q[sl], live[sl] - lag_ns, recv_ns=recv[sl], device_t=device_t[sl], seq=np.arange(n)[sl],
                     true_t_ns=true[sl] - lag_ns)
    return {"true": true - lag_ns, "live": live - lag_ns, "recv": recv, "device_t": device_t}


def test_retime_beats_the_live_fit_and_keeps_it(tmp_path):
    path = tmp_path / "imu.h5"
    d = _imu_file(path)
    live_err = np.abs(d["live"] - d["true"]) * 1e-6
    result = retime(path)
    r = result.streams["imu"]
    assert result.written and r.samples == len(d["true"]) and r.epochs == 1
    assert r.drift_ppm == pytest.approx(100.0, abs=2.0)
    with Recording.open(path) as rec:
        s = rec.stream("imu")
        err = np.abs(s.t_ns - d["true"]) * 1e-6
        np.testing.assert_array_equal(s._group["t_ns_live"][...], d["live"])  # the live estimate kept
        np.testing.assert_array_equal(s.device_t, d["device_t"])  # raw columns untouched
        np.testing.assert_array_equal(s.recv_ns, d["recv"])
        assert np.all(s.t_ns <= s.recv_ns)
    # the smallest injected delay (0.1 ms) is a constant no fit can see; the rest is gone
    assert np.percentile(err, 99) < 0.2 < np.percentile(live_err, 99)
    assert r.error_p99_ms == pytest.approx(np.percentile(err, 99))
    again = retime(path)  # from the raw columns again: the same times
    assert again.streams["imu"].error_p99_ms == r.error_p99_ms


def test_missing_device_times_keep_their_live_time_and_lag_is_subtracted(tmp_path):
    path = tmp_path / "gaps.h5"
    d = _imu_file(path, seconds=20.0, missing=(5, 500, 2000), lag_ms=3.0)
    r = retime(path).streams["imu"]
    assert r.kept == 3
    with Recording.open(path) as rec:
        t = rec.stream("imu").t_ns
    np.testing.assert_array_equal(t[[5, 500, 2000]], d["live"][[5, 500, 2000]])
    err = np.abs(t - d["true"]) * 1e-6
    assert np.percentile(np.delete(err, [5, 500, 2000]), 99) < 0.2


def test_envelope_follows_a_drift_that_changes():
    # 200 s with the drift going from 0 to 50 ppm: one line would be off by ~1 ms at the ends
    rng = np.random.default_rng(0)
    x = np.arange(0, 200, 0.005)
    offset = 0.2 + 0.5 * 50e-6 * x**2 / 200  # drift ramps linearly
    z = offset + rng.uniform(0.0001, 0.008, x.size)
    env, _ = fit_envelope(x, z, window_s=40.0)
    one_line, _ = fit_envelope(x, z, window_s=1000.0)
    floor = 0.0001  # the smallest delay
    assert np.percentile(np.abs(env - offset - floor), 99) < 5e-5
    assert np.percentile(np.abs(one_line - offset - floor), 99) > 5e-4


def test_cli_retime_dry_run_and_json(tmp_path, capsys):
    path = tmp_path / "cli.h5"
    _imu_file(path, seconds=10.0)
    assert main(["retime", str(path), "--dry-run"]) == 0
    assert "dry run" in capsys.readouterr().out
    with h5py.File(path, "r") as f:
        assert "t_ns_live" not in f["imu"]
    assert main(["retime", str(path), "--json"]) == 0
    out = json.loads(capsys.readouterr().out)
    assert out["written"] and out["streams"]["imu"]["samples"] == 2000


def test_a_live_file_is_refused(tmp_path):
    path = tmp_path / "live.h5"
    w = RecordingWriter(path, subject="S1", frame_shape=None, streams={"imu": {"has_recv": True}}, swmr=True)
    w.append("imu", np.array([1, 0, 0, 0], np.float32), 1, recv_ns=2)
    w.flush()
    try:
        with pytest.raises(RecordingError, match="still being recorded"):
            retime(path)
    finally:
        w.close()


def test_int64_device_time_keeps_every_nanosecond(tmp_path):
    ns_1970 = np.array([1_700_000_000_123_456_789, 1_700_000_000_133_456_791], dtype=np.int64)
    spec = {"imu": {"has_device_t": True, "device_t_dtype": "int64", "attrs": {"device_clock": "ns_igtl"}}}
    with RecordingWriter(tmp_path / "ns.h5", subject="S1", frame_shape=None, streams=spec) as w:
        w.append("imu", np.tile(np.float32([1, 0, 0, 0]), (2, 1)), [1, 2], device_t=ns_1970)
    with Recording.open(tmp_path / "ns.h5") as rec:
        np.testing.assert_array_equal(rec.stream("imu").device_t, ns_1970)
    assert int(float(ns_1970[0])) != int(ns_1970[0])  # what a float64 column would have lost


def test_ft_versus_pose_lag_from_a_rocking_press(tmp_path):
    from scipy.spatial.transform import Rotation

    from usdemo.acquire.temporal import calibrate_ft_recording

    rng = np.random.default_rng(1)
    seconds, lag_s = 12.0, 0.025
    t_imu = np.arange(0, seconds, 1 / 200.0)
    t_ft = np.arange(0, seconds, 1 / 1000.0)
    angle = lambda t: np.radians(8.0) * np.sin(2 * np.pi * 0.9 * t)  # noqa: E731
    quat = Rotation.from_rotvec(np.c_[0 * t_imu, angle(t_imu), 0 * t_imu]).as_quat(scalar_first=True)
    wrench = np.zeros((t_ft.size, 6))
    wrench[:, 2] = 8.0 + rng.normal(0, 0.05, t_ft.size)
    wrench[:, 4] = 0.6 * angle(t_ft - lag_s) + rng.normal(0, 0.005, t_ft.size)  # torque follows the tilt, late
    path = tmp_path / "rock.h5"
    with RecordingWriter(path, subject="S1", frame_shape=None, streams={"imu": {}, "ft": {}}) as w:
        w.append("imu", quat.astype(np.float32), (t_imu * 1e9).astype(np.int64))
        w.append("ft", wrench.astype(np.float32), (t_ft * 1e9).astype(np.int64))
    est = calibrate_ft_recording(path, max_lag_s=0.15)
    assert est.lag_ms == pytest.approx(25.0, abs=1.5)
    assert est.correlation > 0.9 and est.frames == t_ft.size
    # a press that does not follow the rocking cannot be calibrated: said plainly
    with RecordingWriter(tmp_path / "flat.h5", subject="S1", frame_shape=None, streams={"imu": {}, "ft": {}}) as w:
        w.append("imu", quat.astype(np.float32), (t_imu * 1e9).astype(np.int64))
        noise = np.zeros((t_ft.size, 6), np.float32)
        noise[:, 2] = rng.normal(8.0, 1.0, t_ft.size)  # a press that ignores the rocking
        w.append("ft", noise, (t_ft * 1e9).astype(np.int64))
    with pytest.raises(RecordingError, match="follows the rocking"):
        calibrate_ft_recording(tmp_path / "flat.h5", max_lag_s=0.15)
