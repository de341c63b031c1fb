"""The guidance process (usdemo.guide.decider): it answers as the guide in this process would, newest request
wins, it shuts down leaving no child, and a model that cannot load or a worker that dies says so in one line."""

import multiprocessing
import os
import time

import numpy as np
import pytest

from usdemo.guide.decider import Decider, GuidanceProcessError

LOAD_S = 300  # spawning a process that imports torch on a busy machine
QUAT, WRENCH = [0.98, 0.1, -0.15, 0.05], [0.2, -0.1, 5.0, 0.0, 0.01, 0.0]


def _image(seed=0, shape=(48, 64, 3)):
    return np.random.default_rng(seed).integers(0, 255, shape, dtype=np.uint8)


def _answers(decider, count, timeout_s=LOAD_S):
    """Poll until ``count`` answers came (waiting on the pipe, never a bare sleep)."""
    got, end = [], time.monotonic() + timeout_s
    while len(got) < count and time.monotonic() < end and not decider.error:
        answer = decider.poll(0.2)
        if answer is not None:
            got.append(answer)
    assert not decider.error, decider.error
    return got


def test_the_worker_answers_as_the_guide_in_this_process_would(tiny_run):
    from usdemo.guide.decision import load_guide

    checkpoint = tiny_run / "best.pt"
    with Decider(checkpoint, "cem", n=200, seed=3) as decider:
        assert decider.wait_ready(LOAD_S)
        assert decider.info["image_size"] == 32 and decider.threads >= 1
        assert decider.info["qt_loaded"] is False  # the worker is core only: spawn inherits nothing of a window
        decider.submit(0, _image(), QUAT, WRENCH)  # resized here to the model's 32x32, as the scorer would
        (answer,) = _answers(decider, 1)
        pid = decider.pid
    assert answer.pid == pid != os.getpid()  # made in the worker, not here
    here = load_guide(checkpoint, "cem", 200, None, 3).decide(_image(), QUAT, WRENCH, frame=0).to_dict()
    got = answer.decision
    assert got["frame"] == answer.frame == answer.view["frame"] == 0
    for key in ("sampler", "accepted", "advice", "why", "n_candidates", "evaluations"):
        assert got[key] == here[key], key
    for key in ("current", "proposed"):
        assert got[key]["quat_wxyz"] == pytest.approx(here[key]["quat_wxyz"], abs=1e-6)
        assert got[key]["wrench"] == pytest.approx(here[key]["wrench"], abs=1e-5)
        assert got[key]["q"] == pytest.approx(here[key]["q"], abs=1e-5)
    v = answer.view  # what the view draws, the cloud as a raster
    assert v["cloud"]["index"].shape == (48, 48) and v["q_current"] == pytest.approx(got["current"]["q"], abs=1e-5)


def test_the_newest_request_wins_and_nothing_queues(tiny_run):
    with Decider(tiny_run / "best.pt", "cem", n=100) as decider:
        assert decider.wait_ready(LOAD_S)
        first = decider.submit(0, _image(0), QUAT, WRENCH)  # the worker is free: it goes at once
        later = [decider.submit(k, _image(k), QUAT, WRENCH) for k in range(1, 5)]  # each replaces the last
        assert decider.dropped == 3
        got = _answers(decider, 2)
        assert [a.request for a in got] == [first, later[-1]] and [a.frame for a in got] == [0, 4]
        assert decider.poll(0.0) is None and decider.idle  # the three stale ones were never made
        assert decider.answered == 2


def test_close_leaves_no_child_process(tiny_run):
    decider = Decider(tiny_run / "best.pt", "cem", n=100)
    decider.start()
    assert decider.wait_ready(LOAD_S)
    decider.submit(0, _image(), QUAT, WRENCH)  # closed with a decision asked for: it still ends
    decider.close()
    assert decider.closed and not decider.ready
    assert decider.pid not in [p.pid for p in multiprocessing.active_children()]
    decider.close()  # twice is harmless


def test_a_decider_closed_before_it_started_never_starts(tmp_path):
    """A window closing while live guidance is only starting: the process is not spawned after the close."""
    decider = Decider(tmp_path / "best.pt")
    decider.close()
    decider.start()
    assert decider.process is None and decider.pid is None and not decider.wait_ready(1.0)


def test_a_model_that_cannot_load_is_one_line(tmp_path):
    garbage = tmp_path / "run" / "best.pt"
    garbage.parent.mkdir()
    garbage.write_bytes(b"not a checkpoint at all" * 10)
    with Decider(garbage) as decider:
        with pytest.raises(GuidanceProcessError, match="not a readable checkpoint") as caught:
            decider.wait_ready(LOAD_S)
    line = str(caught.value)
    assert "\n" not in line and "best.pt" in line and "corrupt" in line, line
    assert decider.error == line
    assert not [p for p in multiprocessing.active_children() if p.pid == decider.pid]


def test_a_worker_that_dies_is_one_line(tiny_run):
    with Decider(tiny_run / "best.pt", "cem", n=100) as decider:
        assert decider.wait_ready(LOAD_S)
        decider.process.kill()
        end = time.monotonic() + LOAD_S
        while not decider.error and time.monotonic() < end:
            decider.poll(0.2)
        assert decider.error.startswith("the guidance process stopped unexpectedly (killed by signal 9)")
        assert "\n" not in decider.error and not decider.ready
        decider.submit(0, _image(), QUAT, WRENCH)  # asked of a dead worker: nothing happens, nothing raises
        assert decider.poll(0.0) is None


def _ended(pid: int) -> bool:
    try:
        with open(f"/proc/{pid}/status") as f:
            return any(line.split()[1:2] == ["Z"] for line in f if line.startswith("State:"))  # a zombie has ended
    except FileNotFoundError:
        return True


@pytest.mark.skipif(not os.path.isdir("/proc/self"), reason="reads /proc")
def test_the_worker_ends_when_the_window_process_is_killed(tiny_run):
    """A window killed outright (no close) leaves no guidance process using a core: the worker sees its pipe close."""
    import subprocess
    import sys

    script = ("import os, signal, sys\n"
              "from usdemo.guide.decider import Decider\n"
              "if __name__ == '__main__':\n"
              f"    d = Decider({str(tiny_run / 'best.pt')!r}, n=50)\n"
              "    d.start()\n"
              "    d.wait_ready(300)\n"
              "    print(d.pid, flush=True)\n"
              "    os.kill(os.getpid(), signal.SIGKILL)\n")
    done = subprocess.run([sys.executable, "-c", script], stdout=subprocess.PIPE, text=True, timeout=LOAD_S)
    assert done.returncode == -9
    pid = int(done.stdout.split()[0])
    end = time.monotonic() + 60
    while not _ended(pid) and time.monotonic() < end:
        time.sleep(0.05)  # polling another process's state: nothing to wait on
    assert _ended(pid)
