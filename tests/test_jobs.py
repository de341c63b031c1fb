"""The job protocol: records, stop flag, result, terminal driver."""

import io
import threading

import pytest

from usdemo.jobs import Progress, StopFlag, run_in_terminal, run_to_end, should_stop


def counting_job(n, stop=None):
    for i in range(n):
        if should_stop(stop):
            yield Progress("stopped", step=i, steps=n, message=f"stopped after {i} of {n}", result=i)
            return i
        yield Progress("step", step=i + 1, steps=n)
    yield Progress("done", step=n, steps=n, message=f"counted {n}", result=n)
    return n


def test_run_to_end_returns_result_and_sees_every_record():
    seen = []
    assert run_to_end(counting_job(4), seen.append) == 4
    assert [e.kind for e in seen] == ["step"] * 4 + ["done"]
    assert seen[-1].final and not seen[0].final
    assert seen[1].fraction == pytest.approx(0.5)
    assert Progress("step").fraction is None


@pytest.mark.parametrize("make_stop", [StopFlag, threading.Event, lambda: (lambda: True)])
def test_stop_flag_kinds_are_honoured(make_stop):
    stop = make_stop()
    if hasattr(stop, "set"):
        stop.set()
    seen = []
    assert run_to_end(counting_job(5, stop), seen.append) == 0
    assert seen[-1].kind == "stopped"


def test_stop_flag_keeps_reason():
    flag = StopFlag()
    assert not flag.is_set()
    flag.set("user pressed Stop")
    assert flag.is_set() and flag.reason == "user pressed Stop"


def test_run_in_terminal_without_tty_prints_nothing():
    out = io.StringIO()
    assert run_in_terminal(counting_job(3), desc="count", stream=out) == 3
    assert out.getvalue() == ""


def test_run_in_terminal_closes_job_on_interrupt():
    closed = []

    def job():
        try:
            yield Progress("step", step=1, steps=2)
            raise KeyboardInterrupt
        finally:
            closed.append(True)

    with pytest.raises(KeyboardInterrupt, match="^$"):
        run_in_terminal(job(), stream=io.StringIO())
    assert closed == [True]
