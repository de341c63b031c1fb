"""The recorder end to end on the simulated rig: completeness, timestamps, crash and
disk-full safety, refusal to overwrite, clean stops."""

from __future__ import annotations

import errno
import json
import os
import signal
import subprocess
import sys
import time

import h5py
import numpy as np
import pytest

from usdemo.acquire.recorder import Recorder
from usdemo.rig import build_rig, simulated_config
from usdemo.errors import RecordingError
from usdemo.recording import Recording

SMALL = dict(video_size=(160, 120), video_fps=30.0, imu_hz=200.0, ft_hz=1000.0)


def _record(path, seconds=2.5, preroll_s=1.0, **sim):
    cfg = simulated_config(**SMALL, **sim)
    with build_rig(cfg) as rig:
        rec = Recorder(path, rig.devices, subject="SIM-01", truth=rig.truth, preroll_s=preroll_s)
        records = list(rec.run(duration_s=seconds, status_interval_s=0.25))
    assert all(r.kind == "status" for r in records[:-1]) and records[-1].final
    return records[-1].result


def test_simulated_recording_is_complete_and_well_stamped(tmp_path):
    path = tmp_path / "r.h5"
    final = _record(path)
    assert final.state == "stopped" and final.error == ""
    with Recording.open(path) as rec:
        assert rec.complete
        for name, rate in (("video", 30.0), ("imu", 200.0), ("ft", 1000.0)):
            st = final.streams[name]
            n = len(rec.stream(name).t_ns)
            assert st.queue_drops == 0
            assert n == st.written
            assert n >= 0.9 * rate * 2.5, f"{name}: {n} samples"
            t = rec.stream(name).t_ns
            assert np.all(np.diff(t) >= 0) or name == "ft"  # reordered UDP may arrive late, stamped true
        truth = rec.sim_truth()
        for name in ("imu", "ft"):
            err = np.abs(rec.stream(name).t_ns - truth[name]["true_t_ns"]) * 1e-6
            naive = np.abs(rec.stream(name).recv_ns - truth[name]["true_t_ns"]) * 1e-6
            # the clock fit beats receive-time stamping (figures: bench/acquire.py)
            assert np.median(err) < np.median(naive)
        kinds = [e.kind for e in rec.events]
        assert kinds[0] == "start" and "stop" in kinds
        assert rec.counters["imu"]["received"] >= rec.counters["imu"]["written"] - 5


def test_never_overwrites(tmp_path):
    path = tmp_path / "r.h5"
    path.write_bytes(b"precious")
    with pytest.raises(RecordingError, match="already exists"):
        Recorder(path, {"imu": object()}, subject="SIM-01")
    assert path.read_bytes() == b"precious"


def test_subject_required(tmp_path):
    with pytest.raises(RecordingError, match="pseudonym"):
        Recorder(tmp_path / "r.h5", {"imu": object()}, subject="  ")


def _cli(*args):
    env = dict(os.environ, PYTHONUNBUFFERED="1")
    return subprocess.Popen([sys.executable, "-m", "usdemo", *args], stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True, env=env)


def _wait_recording(path, proc, timeout=60.0):
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if path.exists():
            try:
                with Recording.open(path) as rec:
                    if len(rec.stream("ft").t_ns) > 2000:
                        return
            except RecordingError:
                pass
        if proc.poll() is not None:
            raise AssertionError(proc.communicate())
        time.sleep(0.2)
    raise AssertionError("recording never started")


def test_sigkill_keeps_everything_older_than_one_second(tmp_path):
    path = tmp_path / "killed.h5"
    proc = _cli("record", str(path), "--video-size", "160x120", "--video-fps", "30", "--quiet")
    try:
        _wait_recording(path, proc)
        time.sleep(1.0)
        kill_ns = time.monotonic_ns()
        proc.send_signal(signal.SIGKILL)
        proc.communicate(timeout=10)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.communicate()
    # usdemo opens it as it is ...
    with Recording.open(path) as rec:
        assert not rec.complete
        t0 = int(rec.attrs["t0_monotonic_ns"])
        for name in ("video", "imu", "ft"):
            t = rec.stream(name).t_ns
            assert len(t) > 0
            assert t0 + t[-1] >= kill_ns - 1_000_000_000, f"{name}: lost more than 1 s"
    # ... and after one `usdemo recover`, so does plain h5py
    out = subprocess.run([sys.executable, "-m", "usdemo", "recover", str(path)], capture_output=True, text=True)
    assert out.returncode == 0, out.stderr
    with h5py.File(path, "r") as f:
        assert f["ft/wrench"].shape[0] > 2000


def test_sigterm_stops_cleanly(tmp_path):
    path = tmp_path / "term.h5"
    proc = _cli("record", str(path), "--video-size", "160x120", "--video-fps", "30", "--quiet")
    try:
        _wait_recording(path, proc)
        proc.send_signal(signal.SIGTERM)
        out, err = proc.communicate(timeout=30)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.communicate()
    assert proc.returncode == 0, err
    assert "stopped" in out
    with Recording.open(path) as rec:
        assert rec.complete
    with h5py.File(path, "r"):  # closed properly: no recover needed
        pass


def test_disk_full_stops_cleanly_with_a_valid_file(tmp_path, monkeypatch):
    """ENOSPC injected in the writer's HDF5 writes: the recording stops, the file keeps
    what was flushed and opens."""
    real = h5py.Dataset.__setitem__
    calls = {"n": 0}

    def failing(self, key, value):
        calls["n"] += 1
        if calls["n"] > 300:
            raise OSError(errno.ENOSPC, "No space left on device")
        return real(self, key, value)

    monkeypatch.setattr(h5py.Dataset, "__setitem__", failing)
    path = tmp_path / "full.h5"
    final = _record(path, seconds=20.0, preroll_s=0.5)
    assert final.state == "stopped"
    assert final.stop_reason == "disk full"
    assert final.elapsed_s < 15.0
    monkeypatch.setattr(h5py.Dataset, "__setitem__", real)
    with Recording.open(path) as rec:
        assert len(rec.stream("ft").t_ns) > 0


def test_disk_low_stops_before_the_disk_is_full(tmp_path, monkeypatch):
    import shutil

    from usdemo.acquire import recorder as recorder_mod

    real = shutil.disk_usage
    seen = {}

    def fake(folder):
        usage = real(folder)
        if (tmp_path / "low.h5").exists():  # the disk "fills" 1.5 s into the recording
            seen.setdefault("t", time.monotonic())
            if time.monotonic() - seen["t"] > 1.5:
                return usage._replace(free=100 * 1024**2)
        return usage

    monkeypatch.setattr(recorder_mod.shutil, "disk_usage", fake)
    path = tmp_path / "low.h5"
    final = _record(path, seconds=20.0, preroll_s=0.5)
    assert final.stop_reason in ("disk almost full", "disk full")
    with Recording.open(path) as rec:
        assert rec.complete
        assert any(e.kind in ("disk_low", "disk_full") for e in rec.events)


def test_roi_is_what_the_file_holds(tmp_path):
    cfg = simulated_config(**SMALL)
    cfg.devices["video"]["roi"] = [10, 20, 100, 80]
    path = tmp_path / "roi.h5"
    with build_rig(cfg) as rig:
        rec = Recorder(path, rig.devices, subject="SIM-01", truth=rig.truth, roi=rig.roi, preroll_s=0.5)
        for _ in rec.run(duration_s=1.0):
            pass
    with Recording.open(path) as r:
        assert r.frame_shape[:2] == (80, 100)
        roi = r.attrs["video_roi_xywh"]
        assert (json.loads(roi) if isinstance(roi, str) else list(roi)) == [10, 20, 100, 80]


def test_recording_is_a_job_that_a_stop_flag_ends(tmp_path):
    from usdemo.jobs import StopFlag

    cfg = simulated_config(**SMALL)
    flag = StopFlag()
    records = []
    with build_rig(cfg) as rig:
        rec = Recorder(tmp_path / "stop.h5", rig.devices, subject="SIM-01", truth=rig.truth, preroll_s=0.2)
        job = rec.run(duration_s=60.0, status_interval_s=0.1, stop=flag)
        for record in job:
            records.append(record)
            if record.kind == "status":
                flag.set()  # the first status: stop now, long before the minute
    final = records[-1]
    assert [r.kind for r in records[:-1]] == ["status"] and final.kind == "stopped"
    assert final.result.stop_reason == "stopped by user" and final.result.elapsed_s < 30
    assert final.message.splitlines()[0].startswith("stopped (stopped by user) after ")
    assert all(f"  {name}" in final.message for name in ("video", "imu", "ft"))
