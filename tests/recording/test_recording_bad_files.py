import re
import shutil

import h5py
import numpy as np
import pytest

from usdemo.errors import RecordingError
from usdemo.recording import Recording


def open_error(path) -> str:
    with pytest.raises(RecordingError, match="^" + re.escape(str(path))) as info:
        Recording.open(path)
    message = str(info.value)
    assert "\n" not in message and message.startswith(str(path)), message
    assert "Traceback" not in message
    return message


def test_missing_path(tmp_path):
    assert "no such file" in open_error(tmp_path / "nope.h5")


def test_folder(tmp_path):
    assert "is a folder" in open_error(tmp_path)


def test_random_bytes_and_empty_file(tmp_path):
    junk = tmp_path / "junk.h5"
    junk.write_bytes(np.random.default_rng(0).integers(0, 256, 10_000, dtype=np.uint8).tobytes())
    assert "not an HDF5 file" in open_error(junk)
    empty = tmp_path / "empty.h5"
    empty.touch()
    assert "not an HDF5 file" in open_error(empty)


def test_hdf5_but_not_a_recording(tmp_path):
    other = tmp_path / "other.h5"
    with h5py.File(other, "w") as f:
        f["x"] = np.arange(3)
    assert "not a usdemo recording" in open_error(other)
    with h5py.File(other, "a") as f:
        f.attrs["format"] = "someone.else"
    assert "'someone.else'" in open_error(other)


def test_newer_format_version(tmp_path, full_file):
    newer = tmp_path / "newer.h5"
    shutil.copy(full_file, newer)
    with h5py.File(newer, "a") as f:
        f.attrs["format_version"] = 2
    message = open_error(newer)
    assert "version 2" in message and "upgrade usdemo" in message


def test_invalid_format_version_and_missing_attribute(tmp_path, full_file):
    bad = tmp_path / "bad.h5"
    shutil.copy(full_file, bad)
    with h5py.File(bad, "a") as f:
        f.attrs["format_version"] = "one"
    assert "invalid format_version" in open_error(bad)
    with h5py.File(bad, "a") as f:
        f.attrs["format_version"] = 1
        del f.attrs["t0_utc_ns"]
    assert "missing root attribute(s) t0_utc_ns" in open_error(bad)


def test_truncated(tmp_path, full_file):
    cut = tmp_path / "cut.h5"
    raw = full_file.read_bytes()
    cut.write_bytes(raw[: len(raw) // 2])
    assert "truncated" in open_error(cut)


def test_missing_stream(tmp_path, full_file):
    damaged = tmp_path / "damaged.h5"
    shutil.copy(full_file, damaged)
    with h5py.File(damaged, "a") as f:
        del f["imu"]
    message = open_error(damaged)
    assert "stream 'imu' is missing" in message


def test_stream_without_its_times(tmp_path, full_file):
    damaged = tmp_path / "no-times.h5"
    shutil.copy(full_file, damaged)
    with h5py.File(damaged, "a") as f:
        del f["ft/t_ns"]
    assert "stream 'ft' is damaged: it has no 't_ns' dataset" in open_error(damaged)


def test_stream_of_the_wrong_shape(tmp_path, full_file):
    damaged = tmp_path / "shape.h5"
    shutil.copy(full_file, damaged)
    with h5py.File(damaged, "a") as f:
        del f["imu/quat_wxyz"]
        f["imu/quat_wxyz"] = np.zeros((3, 3), np.float32)
    assert "stream 'imu' is damaged: quat_wxyz is float32 (3, 3), expected float32 (N, 4)" in open_error(damaged)


def test_asking_for_a_stream_the_file_does_not_have(tmp_path, full_file):
    with Recording.open(full_file) as rec:
        with pytest.raises(RecordingError, match=r"has no 'tracker' stream \(it has: video, imu, ft\)") as info:
            rec.stream("tracker")
        assert "\n" not in str(info.value)
        with pytest.raises(IndexError, match="out of range"):
            rec.frame(10_000)


def test_corrupt_chunk_is_reported_in_one_line(tmp_path):
    from usdemo.recording import RecordingWriter

    path = tmp_path / "corrupt.h5"
    frames = np.random.default_rng(0).integers(0, 256, (2, 64, 64, 3), dtype=np.uint8)
    with RecordingWriter(path, subject="S1", frame_shape=(64, 64), streams={}, compression="zstd-1") as w:
        w.append("video", frames, [0, 1])
    with h5py.File(path, "r") as f:
        offset = f["video/frames"].id.get_chunk_info(1).byte_offset
    raw = bytearray(path.read_bytes())
    raw[offset : offset + 64] = bytes(64)  # destroy the second frame's compressed bytes
    path.write_bytes(bytes(raw))
    with Recording.open(path) as rec:
        np.testing.assert_array_equal(rec.frame(0), frames[0])
        with pytest.raises(RecordingError, match="cannot read /video/frames") as info:
            rec.frame(1)
    assert "\n" not in str(info.value)
