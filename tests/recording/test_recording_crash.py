"""A SWMR recording read while written, and a writer killed with SIGKILL, then recovered."""

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import h5py
import numpy as np
import pytest

from usdemo.errors import RecordingError
from usdemo.recording import Recording, recover, rewrite
from usdemo.recording.summary import summarize

pytestmark = pytest.mark.skipif(sys.platform == "win32", reason="SIGKILL and flock are POSIX")

CHILD = Path(__file__).with_name("swmr_child.py")
ROOT = Path(__file__).resolve().parents[2]


class Writer:
    """The child writer process and what it has reported flushed."""

    def __init__(self, path: Path):
        env = dict(os.environ, PYTHONPATH=str(ROOT) + os.pathsep + os.environ.get("PYTHONPATH", ""))
        self.proc = subprocess.Popen([sys.executable, str(CHILD), str(path)], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=env)
        self.flushed = {"video": 0, "imu": 0, "ft": 0}
        self.t0_ns = int(self._line().split()[1])

    def _line(self) -> str:
        line = self.proc.stdout.readline()
        if not line:
            self.proc.wait(10)
            pytest.fail(f"writer exited ({self.proc.returncode}): {self.proc.stderr.read()[-2000:]}")
        return line

    def wait_flushes(self, k: int) -> dict:
        for _ in range(k):
            fields = self._line().split()[1:]
            self.flushed = {key: int(value) for key, value in (f.split("=") for f in fields)}
        return dict(self.flushed)

    def kill(self) -> None:
        if self.proc.poll() is None:
            os.kill(self.proc.pid, signal.SIGKILL)
        self.proc.wait(10)
        self.proc.stdout.close()
        self.proc.stderr.close()


@pytest.fixture
def writer(tmp_path):
    w = Writer(tmp_path / "live.h5")
    yield w
    w.kill()


def check_intact(rec: Recording, at_least: dict) -> None:
    """Everything the writer reported flushed is there, with the values it wrote."""
    for name, n in at_least.items():
        assert len(rec.stream(name)) >= n, name
    ft = rec.stream("ft")
    np.testing.assert_array_equal(ft.seq, np.arange(len(ft)))
    np.testing.assert_array_equal(ft.values()[:, 0], np.arange(len(ft)))
    assert (np.diff(ft.t_ns) >= 0).all() and (ft.recv_ns == ft.t_ns).all()
    np.testing.assert_array_equal(rec.stream("imu").seq, np.arange(len(rec.stream("imu"))))
    n = rec.n_frames
    pixels = rec.frames(np.arange(n))[:, 0, 0, 0]
    np.testing.assert_array_equal(pixels, np.arange(n) % 256)


def test_swmr_file_is_readable_while_being_written(writer, tmp_path):
    path = tmp_path / "live.h5"
    first = writer.wait_flushes(2)
    with pytest.raises(OSError, match="already open for write"):
        h5py.File(path, "r")  # plain h5py refuses a file a SWMR writer holds: documented
    with h5py.File(path, "r", swmr=True) as f:
        assert f["ft/wrench"].shape[0] >= first["ft"]
    with Recording.open(path) as rec:
        assert rec.live and not rec.complete
        check_intact(rec, first)
        before = len(rec.stream("ft"))
        with pytest.raises(RecordingError, match="still being recorded"):
            recover(path)
        writer.wait_flushes(2)
        rec.refresh()
        assert len(rec.stream("ft")) > before
        check_intact(rec, writer.flushed)
        assert summarize(rec)["streams"]["ft"]["count"] == len(rec.stream("ft"))


@pytest.mark.parametrize("delay_s", [0.0, 0.13])
def test_sigkill_then_recover_keeps_every_flushed_sample(writer, tmp_path, delay_s):
    path = tmp_path / "live.h5"
    writer.wait_flushes(5)  # >= 1 s of recording
    time.sleep(delay_s)  # land the kill at another phase of the flush cycle
    flushed = dict(writer.flushed)
    writer.kill()

    with pytest.raises(OSError, match="already open for write"):
        h5py.File(path, "r")
    with Recording.open(path) as rec:  # usdemo reads the crashed file without recovery
        assert rec.live and not rec.complete
        check_intact(rec, flushed)
    copy = rewrite(path, tmp_path / "copy.h5")  # a clean copy, source untouched
    with h5py.File(copy, "r") as f:
        assert f["ft/t_ns"].shape[0] >= flushed["ft"]

    result = recover(path)
    assert result.action == "cleared-flags" and not result.complete
    assert all(result.samples[k] >= v for k, v in flushed.items())
    with h5py.File(path, "r") as f:
        assert f["ft/wrench"].shape[0] >= flushed["ft"] and f.attrs["subject"] == "crash-test"
    with Recording.open(path) as rec:
        assert not rec.live
        check_intact(rec, flushed)
        assert [e.kind for e in rec.events] == ["start"]
    assert recover(path).action == "none"


def test_recover_refuses_what_it_cannot_help(tmp_path, full_file):
    assert recover(full_file).action == "none"
    junk = tmp_path / "junk.h5"
    junk.write_bytes(b"not hdf5 at all" * 10)
    with pytest.raises(RecordingError, match="not an HDF5 file"):
        recover(junk)
    with pytest.raises(RecordingError, match="no such file"):
        recover(tmp_path / "nope.h5")


def test_a_writer_behind_flushes_by_the_samples_age_not_by_when_it_got_them(tmp_path):
    """Samples that waited 0.3 s in a queue are due at once: a crash loses at most the flush interval of acquisition."""
    from usdemo.recording import RecordingWriter

    kept = {}
    for by_sample in (False, True):
        t0 = time.monotonic_ns() - 1_000_000_000  # the recording began a second ago
        w = RecordingWriter(tmp_path / f"aged-{by_sample}.h5", subject="S1", frame_shape=None,
                            streams={"imu": {"nominal_rate_hz": 100.0}}, swmr=True, flush_interval_s=0.25,
                            t0_monotonic_ns=t0, age_from_sample_time=by_sample)
        acquired = time.monotonic_ns() - t0 - 300_000_000  # acquired 0.3 s ago, handed over only now
        w.append("imu", np.tile([1.0, 0, 0, 0], (3, 1)).astype(np.float32), acquired + np.arange(3) * 10_000_000)
        kept[by_sample] = w.written["imu"]
        w.close()
    assert kept == {False: 0, True: 3}
