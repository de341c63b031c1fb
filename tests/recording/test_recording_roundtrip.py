import collections
import json

import h5py
import numpy as np
import pytest
from recording_data import FRAME_SHAPE, make_data, write_full

from usdemo.errors import ConfigError, RecordingError
from usdemo.recording import FORMAT, FORMAT_VERSION, DiskFullError, Recording, RecordingWriter, rewrite
from usdemo.recording.summary import summarize


def test_every_field_round_trips(full_file, data):
    with Recording.open(full_file) as rec:
        assert rec.streams == ["video", "imu", "ft"]
        assert rec.format_version == FORMAT_VERSION and rec.attrs["format"] == FORMAT
        assert (rec.subject, rec.operator, rec.notes) == ("S07", "op A", "left kidney, no patient names")
        assert len(rec.session_id) == 36 and rec.created_utc.endswith("+00:00")
        assert rec.attrs["software_version"].startswith("usdemo ")
        assert rec.attrs["rig"] == "sim rig" and json.loads(rec.attrs["study"]) == {"arm": 2}
        assert rec.t0_monotonic_ns == 123_000_000_000
        assert rec.utc_ns(5) == 1_700_000_000_000_000_005
        assert rec.complete and not rec.live
        assert rec.n_frames == len(data["video"]["t_ns"]) and rec.frame_shape == FRAME_SHAPE
        for name in ("video", "imu", "ft"):
            s, d = rec.stream(name), data[name]
            assert len(s) == len(d["t_ns"])
            np.testing.assert_array_equal(s.t_ns, d["t_ns"])
            np.testing.assert_array_equal(s.values(), d["data"].astype(s.data.dtype))
            assert s.attrs["source"].endswith(":sim") and s.nominal_rate_hz > 0
        video, imu, ft = rec.stream("video"), rec.stream("imu"), rec.stream("ft")
        np.testing.assert_array_equal(imu.seq, data["imu"]["seq"])
        np.testing.assert_array_equal(imu.recv_ns, data["imu"]["recv_ns"])
        np.testing.assert_allclose(imu.device_t, data["imu"]["device_t"])
        assert video.seq is None and video.recv_ns is not None
        assert ft.recv_ns is None and ft.device_t is None
        assert ft.attrs["counts_per_force"] == 1000000
        assert "+z pressing into the skin" in ft.attrs["units"]
        np.testing.assert_array_equal(rec.frame(3), data["video"]["data"][3])
        np.testing.assert_array_equal(rec.frame(-1), data["video"]["data"][-1])
        np.testing.assert_array_equal(rec.frames([5, 1, 5]), data["video"]["data"][[5, 1, 5]])


def test_events_counters_and_sim_truth(full_file, data):
    with Recording.open(full_file) as rec:
        kinds = [(e.t_ns, e.kind, e.detail) for e in rec.events]
        assert kinds[:3] == [(0, "start", "recording started"), (500_000_000, "marker", "operator pressed M"), (999_000_000, "stop", "")]
        assert kinds[-1][1] == "closed"
        c = rec.counters
        assert c["imu"]["received"] == 205 and c["imu"]["dropped"] == 5 and c["imu"]["crc_errors"] == 2
        assert c["imu"]["written"] == len(data["imu"]["t_ns"]) and c["ft"]["duplicates"] == 3
        truth = rec.sim_truth()
        assert truth["attrs"] == {"subject": {"depth_mm": 80.0, "id": 3}, "seed": 5, "truth_streams": ["video", "imu", "ft"]}
        for name in ("video", "imu", "ft"):
            np.testing.assert_array_equal(truth[name]["true_t_ns"], data[name]["t_ns"] - 50_000)
        n = rec.n_frames
        np.testing.assert_allclose(truth["video"]["q_star"], np.linspace(0, 1, n), rtol=1e-6)
        np.testing.assert_array_equal(truth["video"]["label"], np.arange(n) % 2)
        assert truth["video"]["offset_mm"].shape == (n, 2)


def test_summary_reports_rates_gaps_and_counters(full_file):
    with Recording.open(full_file) as rec:
        s = summarize(rec)
    json.dumps(s)  # `usdemo info --json` prints it as it is
    assert s["subject"] == "S07" and s["complete"] and s["events"]["by_kind"]["marker"] == 1
    ft = s["streams"]["ft"]
    assert ft["count"] == 1000 and ft["rate_ratio"] == pytest.approx(1.0, abs=0.01)
    assert ft["gaps"]["count"] == 0 and ft["counters"]["duplicates"] == 3
    assert s["streams"]["imu"]["optional"] == ["recv_ns", "device_t", "seq"]
    assert s["compression"] == "lz4" and s["simulated"]


def test_summary_counts_gaps(tmp_path):
    t = np.r_[np.arange(100), np.arange(150, 200), np.arange(260, 300)] * 10_000_000  # 100 Hz, two holes
    with RecordingWriter(tmp_path / "g.h5", subject="S1", frame_shape=None, streams={"ft": {"nominal_rate_hz": 100}}) as w:
        w.append("ft", np.zeros((len(t), 6)), t)
    with Recording.open(tmp_path / "g.h5") as rec:
        gaps = summarize(rec)["streams"]["ft"]["gaps"]
    assert gaps["count"] == 2 and gaps["largest_s"] == pytest.approx(0.61) and gaps["missing_estimate"] == 50 + 60


@pytest.mark.parametrize("compression", ["none", "lzf", "gzip-1", "blosc-lz4", "zstd-1"])
def test_each_filter_stores_frames_exactly(tmp_path, compression):
    frames = np.random.default_rng(1).integers(0, 256, (3, 16, 20, 3), dtype=np.uint8)
    with RecordingWriter(tmp_path / "c.h5", subject="S1", frame_shape=(16, 20), streams={}, compression=compression) as w:
        w.append("video", frames, [0, 10, 20])
    with Recording.open(tmp_path / "c.h5") as rec:
        np.testing.assert_array_equal(rec.frames([0, 1, 2]), frames)
        assert rec.stream("video").data.chunks == (1, 16, 20, 3)


def test_refuses_to_overwrite(tmp_path):
    path = tmp_path / "taken.h5"
    path.write_bytes(b"someone's data")
    with pytest.raises(RecordingError, match="already exists"):
        RecordingWriter(path, subject="S1", frame_shape=None)
    assert path.read_bytes() == b"someone's data"


def test_file_appears_only_when_valid_and_name_race_keeps_both(tmp_path):
    path = tmp_path / "late.h5"
    w = RecordingWriter(path, subject="S1", frame_shape=None)
    w.append("imu", [1, 0, 0, 0], 0)
    assert not path.exists()  # a non-SWMR file is published at close, complete
    path.write_bytes(b"arrived meanwhile")
    with pytest.raises(RecordingError, match="kept as"):
        w.close()
    assert path.read_bytes() == b"arrived meanwhile"
    kept = [p for p in tmp_path.iterdir() if p.name.endswith(".part")]
    assert len(kept) == 1
    with Recording.open(kept[0]) as rec:
        assert len(rec.stream("imu")) == 1


def test_swmr_file_is_published_at_start(tmp_path):
    path = tmp_path / "live.h5"
    w = RecordingWriter(path, subject="S1", frame_shape=None, swmr=True)
    assert not path.exists()
    w.start()
    assert path.exists() and not list(tmp_path.glob("*.part"))
    w.close()
    with h5py.File(path, "r") as f:  # closed properly: plain h5py opens it
        assert f.attrs["format"] == FORMAT


def test_bad_arguments_are_reported(tmp_path):
    with pytest.raises(RecordingError, match="pseudonym"):
        RecordingWriter(tmp_path / "a.h5", subject=" ", frame_shape=None)
    with pytest.raises(ConfigError, match="unknown compression"):
        RecordingWriter(tmp_path / "a.h5", subject="S1", frame_shape=(8, 8), compression="jpeg")
    with pytest.raises(RecordingError, match="does not exist"):
        RecordingWriter(tmp_path / "no" / "a.h5", subject="S1", frame_shape=None)
    with pytest.raises(ValueError, match="unknown spec keys"):
        RecordingWriter(tmp_path / "a.h5", subject="S1", frame_shape=None, streams={"imu": {"rate": 5}})
    with pytest.raises(ValueError, match="format's own"):
        RecordingWriter(tmp_path / "a.h5", subject="S1", frame_shape=None, extra_attrs={"subject": "x"})
    assert not list(tmp_path.iterdir())  # nothing left behind
    with RecordingWriter(tmp_path / "b.h5", subject="S1", frame_shape=(4, 4), streams={"imu": {"has_seq": True}}) as w:
        with pytest.raises(ValueError, match="shape"):
            w.append("video", np.zeros((4, 5, 3), np.uint8), 0)
        with pytest.raises(ValueError, match="uint8"):
            w.append("video", np.zeros((4, 4, 3)), 0)
        with pytest.raises(ValueError, match="seq is required"):
            w.append("imu", [1, 0, 0, 0], 0)
        with pytest.raises(ValueError, match="not declared"):
            w.append("imu", [1, 0, 0, 0], 0, seq=1, recv_ns=3)
        with pytest.raises(ValueError, match="true_t_ns"):
            w.append("imu", [1, 0, 0, 0], 0, seq=1, true_t_ns=0)
        with pytest.raises(ValueError, match="no stream"):
            w.append("ft", np.zeros(6), 0)
        with pytest.raises(ValueError, match="unknown counter"):
            w.set_counters("imu", {"recieved": 3})
        with pytest.raises(ValueError, match="shape"):
            w.append("imu", np.zeros((2, 4)), [0, 1, 2], seq=[0, 1])


def test_disk_full_stops_cleanly_and_leaves_a_valid_file(tmp_path, monkeypatch):
    import usdemo.recording.writer as writer_module

    path = tmp_path / "full-disk.h5"
    w = RecordingWriter(path, subject="S1", frame_shape=None, swmr=True, min_free_bytes=1 << 30)
    w.append("ft", np.ones((10, 6)), np.arange(10))
    w.flush()  # plenty of room in the real tmp dir... unless it is really that full
    usage = collections.namedtuple("usage", "total used free")
    monkeypatch.setattr(writer_module.shutil, "disk_usage", lambda _: usage(10 << 30, 10 << 30, 5 << 20))
    w.append("ft", np.ones((5, 6)), np.arange(10, 15))
    with pytest.raises(DiskFullError, match="disk full"):
        w.flush()
    with pytest.raises(DiskFullError, match=r"disk full \(5 MiB free"):
        w.append("ft", np.ones(6), 20)
    w.close()
    w.close()  # idempotent
    with h5py.File(path, "r"), Recording.open(path) as rec:
        assert len(rec.stream("ft")) == 15
        assert [e.kind for e in rec.events] == ["disk_full", "closed"] and rec.complete
    with pytest.raises(DiskFullError, match="only 5 MiB free"):
        RecordingWriter(tmp_path / "never.h5", subject="S1", frame_shape=None)
    assert not (tmp_path / "never.h5").exists()


def test_a_failing_disk_stops_the_writer_and_close_still_leaves_a_file(tmp_path, monkeypatch):
    path = tmp_path / "enospc.h5"
    w = RecordingWriter(path, subject="S1", frame_shape=None, swmr=True)
    w.append("ft", np.ones((10, 6)), np.arange(10))
    w.flush()

    def no_space():
        raise OSError(28, "No space left on device")

    monkeypatch.setattr(w._f, "flush", no_space)
    w.append("ft", np.ones((5, 6)), np.arange(10, 15))
    with pytest.raises(DiskFullError, match="disk full while writing") as info:
        w.flush()
    assert "\n" not in str(info.value)
    with pytest.raises(DiskFullError, match="disk full while writing"):
        w.event(20, "marker")
    monkeypatch.undo()
    w.close()
    with Recording.open(path) as rec:
        assert len(rec.stream("ft")) >= 10 and not rec.complete


def test_abort_closes_without_writing_and_never_raises(tmp_path):
    path = tmp_path / "aborted.h5"
    w = RecordingWriter(path, subject="S1", frame_shape=None, swmr=True, flush_interval_s=60)
    w.append("ft", np.ones((10, 6)), np.arange(10))
    w.flush()
    w.append("ft", np.ones((5, 6)), np.arange(10, 15))  # buffered, dropped by abort
    w.abort()
    w.abort()
    w.close()  # already closed: nothing to do
    with h5py.File(path, "r"), Recording.open(path) as rec:
        assert len(rec.stream("ft")) == 10 and not rec.complete


def test_buffers_reused_by_the_caller_do_not_change_what_is_written(tmp_path):
    frame = np.zeros((4, 4, 3), np.uint8)
    t = np.zeros(1, np.int64)
    with RecordingWriter(tmp_path / "reuse.h5", subject="S1", frame_shape=(4, 4), streams={}, flush_interval_s=60) as w:
        for i in range(3):
            frame[...] = i  # one capture buffer, refilled every frame
            t[0] = 10 * i
            w.append("video", frame, t)
    with Recording.open(tmp_path / "reuse.h5") as rec:
        assert rec.frames([0, 1, 2])[:, 0, 0, 0].tolist() == [0, 1, 2]
        assert rec.stream("video").t_ns.tolist() == [0, 10, 20]


def test_recording_without_video_and_a_custom_stream(tmp_path):
    streams = {"imu": {}, "tracker": {"shape": (4, 4), "dtype": "float64", "nominal_rate_hz": 50, "units": "4x4 ProbeToReference"}}
    with RecordingWriter(tmp_path / "t.h5", subject="S1", frame_shape=None, streams=streams) as w:
        w.append("tracker", np.eye(4)[None].repeat(3, 0), [0, 20_000_000, 40_000_000])
        assert w.written == {"imu": 0, "tracker": 0}
    with Recording.open(tmp_path / "t.h5") as rec:
        assert rec.streams == ["imu", "tracker"] and rec.n_frames == 0 and rec.frame_shape is None
        assert rec.stream("tracker").values().shape == (3, 4, 4) and rec.sim_truth() is None
        with pytest.raises(RecordingError, match="has no 'video' stream"):
            rec.frame_samples()
        with pytest.raises(RecordingError, match="no usable samples"):
            rec.pose_at([0])


def test_rewrite_recompresses_for_tools_without_plugins(tmp_path, full_file, data):
    out = rewrite(full_file, tmp_path / "portable.h5", compression="gzip-1")
    with h5py.File(out, "r") as f:
        assert f["video/frames"].compression == "gzip" and f["video"].attrs["compression"] == "gzip-1"
    with Recording.open(out) as rec:
        np.testing.assert_array_equal(rec.frames(range(rec.n_frames)), data["video"]["data"])
        np.testing.assert_array_equal(rec.stream("imu").seq, data["imu"]["seq"])
        assert rec.complete and rec.sim_truth()["attrs"]["seed"] == 5
    with pytest.raises(RecordingError, match="already exists"):
        rewrite(full_file, out)


def test_swmr_writer_round_trips_too(tmp_path):
    data = make_data(seconds=0.5, seed=3)
    write_full(tmp_path / "s.h5", data, swmr=True, flush_interval_s=0.01)
    with h5py.File(tmp_path / "s.h5", "r") as f:
        assert f["ft/wrench"].shape == (500, 6)
    with Recording.open(tmp_path / "s.h5") as rec:
        np.testing.assert_array_equal(rec.stream("ft").seq, data["ft"]["seq"])
        assert rec.complete
