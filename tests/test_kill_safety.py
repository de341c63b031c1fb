"""SIGKILL at known points while usdemo writes: merged labels and `recover` clearing a
crashed recording's flags in place. Each child process kills itself at one chosen point
(injected, not timed), and the test checks what a user finds afterwards: whole files,
the old or the new content, and a second run that finishes the job."""

from __future__ import annotations

import json
import signal
import subprocess
import sys

import h5py
import numpy as np
import pytest

from usdemo.annotate import LabelError, LabelStore, RecordingRef, load_merged_labels, merge_and_save
from usdemo.annotate.csvio import read_merged_csv
from usdemo.recording import Recording, recover

pytestmark = pytest.mark.skipif(sys.platform == "win32", reason="SIGKILL is POSIX")

SESSION = "6f1c2a4e-0000-4000-8000-0000000000ff"
N = 60


def _child(code: str, *args) -> subprocess.CompletedProcess:
    out = subprocess.run([sys.executable, "-c", code, *map(str, args)], capture_output=True, text=True, timeout=120)
    assert out.returncode == -signal.SIGKILL, (out.returncode, out.stdout, out.stderr)
    assert "killing" in out.stdout
    return out


# -- merged labels --------------------------------------------------------------------------

# Merge, and SIGKILL at `point`: "csv" while merged.csv's temporary file is half written,
# "json" while merged.json's is (merged.csv already replaced), "done" right after both.
KILL_MERGE = r"""
import os, signal, sys
from usdemo.annotate import LabelStore, RecordingRef, merge_and_save
root, session, n, point = sys.argv[1], sys.argv[2], int(sys.argv[3]), sys.argv[4]
real = os.replace

def kill():
    print("killing", flush=True)
    os.kill(os.getpid(), signal.SIGKILL)

def replace(src, dst):
    name = os.path.basename(str(dst))
    if point in ("csv", "json") and name == f"merged.{point}":
        size = os.path.getsize(src)
        with open(src, "r+b") as fh:
            fh.truncate(size // 2)
        kill()
    real(src, dst)
    if point == "done" and name == "merged.json":
        kill()

os.replace = replace
merge_and_save([(RecordingRef(session, n), LabelStore.for_study(root))])
"""


def _label(store, ref, name, cut):
    with store.open(ref, name) as labels:
        labels.set_range(0, cut, 1)
        labels.set_range(cut, N, 0)


@pytest.mark.parametrize("point", ["csv", "json", "done"])
def test_sigkill_while_merged_labels_are_written(tmp_path, point):
    store, ref = LabelStore.for_study(tmp_path), RecordingRef(SESSION, N)
    for name, cut in (("a", 20), ("b", 25), ("c", 30)):
        _label(store, ref, name, cut)
    [old] = merge_and_save([(ref, store)])
    old_labels, old_json = load_merged_labels(SESSION, study=tmp_path), old.json_path.read_text()
    _label(store, ref, "b", 40)  # b changes its mind: the next merge differs
    _label(store, ref, "c", 45)
    _child(KILL_MERGE, tmp_path, SESSION, N, point)

    # Whatever the point, each file is whole: the CSV reads, the JSON parses.
    assert read_merged_csv(old.csv_path).size == N
    sidecar = json.loads(old.json_path.read_text())
    if point == "csv":  # nothing was replaced: the old merge, intact and current
        assert old.json_path.read_text() == old_json
        assert np.array_equal(load_merged_labels(SESSION, study=tmp_path, on_stale="ignore"), old_labels)
    elif point == "json":  # new CSV, old JSON: the pair is recognised as not matching, never misread
        assert old.json_path.read_text() == old_json
        with pytest.raises(LabelError, match=r"does not match merged\.json .* run 'usdemo labels merge' again"):
            load_merged_labels(SESSION, study=tmp_path)
    else:  # both replaced: the new merge, current
        assert sidecar != json.loads(old_json)
        done = load_merged_labels(SESSION, study=tmp_path, on_stale="error")
    # merging again (the journals are the source) gives the new labels in every case
    merge_and_save([(ref, store)])
    new = load_merged_labels(SESSION, study=tmp_path, on_stale="error")
    assert not np.array_equal(new, old_labels)
    if point == "done":
        assert np.array_equal(done, new)


# -- recover, clearing the flags in place -----------------------------------------------------

# A SWMR writer that flushes twice and is killed: a crashed recording.
CRASH_WRITER = r"""
import os, signal, sys
import numpy as np
from usdemo.recording import RecordingWriter
w = RecordingWriter(sys.argv[1], subject="kill-test", frame_shape=(8, 8), streams={"ft": {"has_seq": True}}, swmr=True)
w.event(0, "start", "")
for i in range(2):
    seq = np.arange(i * 100, (i + 1) * 100)
    w.append("ft", np.c_[seq, np.zeros((100, 5))], seq * 1000, seq=seq)
    w.append("video", np.zeros((5, 8, 8, 3), np.uint8), np.arange(5) * 1000 + i * 100_000)
    w.flush()
print("killing", flush=True)
os.kill(os.getpid(), signal.SIGKILL)
"""

# `recover` in place, SIGKILLed at `point`: "write" just before the superblock is written,
# "sync" after it is written but before it is synced.
KILL_RECOVER = r"""
import builtins, os, signal, sys
import usdemo.recording.recover
rec_mod = sys.modules["usdemo.recording.recover"]  # the package exports a function of that name
path, point = sys.argv[1], sys.argv[2]

def kill():
    print("killing", flush=True)
    os.kill(os.getpid(), signal.SIGKILL)

class Handle:
    def __init__(self, fh):
        self.fh = fh
    def __enter__(self):
        return self
    def __exit__(self, *exc):
        self.fh.close()
    def write(self, data):
        if point == "write":
            kill()
        return self.fh.write(data)
    def flush(self):
        self.fh.flush()
        if point == "sync":
            kill()
    def __getattr__(self, name):
        return getattr(self.fh, name)

def patched_open(file, mode="r", *a, **k):
    fh = builtins.open(file, mode, *a, **k)
    return Handle(fh) if mode == "r+b" else fh

rec_mod.open = patched_open
rec_mod.recover(path)
"""


@pytest.mark.parametrize("point", ["write", "sync"])
def test_sigkill_during_recover_then_recover_again(tmp_path, point):
    path = tmp_path / "crashed.h5"
    _child(CRASH_WRITER, path)
    with Recording.open(path) as rec:  # usdemo reads the crashed file as it is
        before = {name: rec.stream(name).n for name in rec.streams}
        assert not rec.complete and before["ft"] == 200
    with pytest.raises(OSError, match="already open for write"):
        h5py.File(path, "r")
    _child(KILL_RECOVER, path, point)
    with Recording.open(path) as rec:  # still a recording after the kill
        assert {name: rec.stream(name).n for name in rec.streams} == before
    out = subprocess.run([sys.executable, "-m", "usdemo", "recover", str(path)], capture_output=True, text=True, timeout=120)
    assert out.returncode == 0, out.stderr
    with h5py.File(path, "r") as f:  # plain h5py opens it now
        np.testing.assert_array_equal(f["ft/seq"][:200], np.arange(200))
    result = recover(path)  # and a third recover has nothing left to do
    assert result.action == "none" and result.samples == before
