"""gui/worker.py: any job runs off the GUI thread; its records, result or error arrive as queued signals."""

from __future__ import annotations

import threading

import pytest

from usdemo.errors import ConfigError
from usdemo.gui.worker import JobWorker
from usdemo.jobs import Progress, should_stop


def counting_job(n, gate=None, seen_threads=None):
    def make(stop):
        def job():
            done = 0
            for k in range(n):
                if seen_threads is not None:
                    seen_threads.add(threading.get_ident())
                if gate is not None and k == 1:
                    gate.wait(10)  # the test stops the job while it is here
                if should_stop(stop):
                    yield Progress("stopped", step=done, steps=n, result=done)
                    return done
                done += 1
                yield Progress("step", step=done, steps=n)
            yield Progress("done", step=done, steps=n, result=done)
            return done
        return job()
    return make


def test_records_and_result_arrive_in_the_gui_thread(qtbot):
    threads = set()
    worker = JobWorker(counting_job(5, seen_threads=threads), name="count")
    records, gui_threads = [], set()

    def got(record):
        records.append(record)
        gui_threads.add(threading.get_ident())

    worker.progress.connect(got)
    with qtbot.waitSignal(worker.finished, timeout=10000) as finished:
        worker.start()
    assert finished.args == [5]
    assert [r.step for r in records] == [1, 2, 3, 4, 5, 5] and records[-1].kind == "done"
    assert gui_threads == {threading.get_ident()} and threading.get_ident() not in threads
    assert worker.close()


def test_stop_ends_the_job_with_what_it_did(qtbot):
    gate = threading.Event()
    worker = JobWorker(counting_job(100, gate=gate))
    records = []
    worker.progress.connect(records.append)
    worker.start()
    qtbot.waitUntil(lambda: len(records) == 1, timeout=10000)
    worker.stop()
    with qtbot.waitSignal(worker.finished, timeout=10000) as finished:
        gate.set()
    assert finished.args == [1] and records[-1].kind == "stopped"
    assert worker.stop_flag.reason == "stopped by user"


@pytest.mark.parametrize("exc, message", [
    (ConfigError("bad option; fix it"), "bad option; fix it"),
    (ValueError("boom"), "internal error: ValueError: boom (see the log)"),
])
def test_a_failing_job_sends_one_line(qtbot, caplog, exc, message):
    def make(stop):
        yield Progress("step", step=1, steps=2)
        raise exc

    worker = JobWorker(make, name="broken")
    finished = []
    worker.finished.connect(finished.append)
    with qtbot.waitSignal(worker.failed, timeout=10000) as failed:
        worker.start()
    assert failed.args == [message] and finished == []
    assert worker.close()


def test_close_stops_a_running_job_and_waits(qtbot):
    gate = threading.Event()
    worker = JobWorker(counting_job(100, gate=gate))
    worker.start()
    qtbot.waitUntil(lambda: worker.running, timeout=10000)
    threading.Timer(0.0, gate.set).start()
    assert worker.close(timeout=10)
    assert not worker.running
    with pytest.raises(RuntimeError, match="was started already"):
        worker.start()


def test_a_job_faster_than_the_gui_leaves_its_timers_and_input_alive(qtbot):
    # Live guidance makes decisions faster than a busy GUI thread draws them. Queued one by
    # one, its records kept the GUI thread's event queue from ever emptying: paints went
    # on, timers and clicks waited. Newest-only: one delivery pending at most, the last step kept.
    from PySide6.QtCore import QTimer

    flood = threading.Event()

    def make(stop):
        def job():
            k = 0
            while not should_stop(stop):
                k += 1
                yield Progress("step", step=k)
                if k == 2000:
                    flood.set()
            yield Progress("done", step=k, result=k)
            return k
        return job()

    worker = JobWorker(make, "flood", newest_step_only=True)
    got, ticks, done = [], [], []
    worker.progress.connect(lambda r: got.append(("sent", r.step)) if r.kind == "step" else None)
    worker.finished.connect(done.append)

    def tick():  # what the view's render timer does: take the newest step, if any
        ticks.append(worker.running)
        record = worker.take_step()
        if record is not None:
            got.append(record.step)

    timer = QTimer()
    timer.timeout.connect(tick)
    timer.start(20)
    worker.start()
    try:
        qtbot.waitUntil(lambda: flood.is_set() and sum(ticks) >= 5, timeout=60_000)  # timers fire while it floods
    finally:
        worker.stop()
    qtbot.waitUntil(lambda: bool(done), timeout=60_000)
    timer.stop()
    assert got and all(isinstance(k, int) for k in got)  # no step record was sent through the event queue
    assert got == sorted(got) and len(got) < done[0] and worker.steps_replaced > 0


def test_a_worker_deleted_while_its_job_runs_hears_nothing_and_its_thread_ends_cleanly(qtbot):
    """The job's thread hands records over through usdemo.gui.relay, never a signal of the worker: deleting the
    worker (its view closed) while the thread still posts raises nothing in the thread and delivers nothing."""
    import shiboken6
    from PySide6.QtWidgets import QWidget

    gate, view, heard, errors = threading.Event(), QWidget(), [], []
    worker = JobWorker(counting_job(20, gate=gate), name="count", parent=view)
    worker.progress.connect(heard.append)
    worker.finished.connect(heard.append)
    previous = threading.excepthook
    threading.excepthook = lambda args: errors.append(args.exc_value)
    try:
        worker.start()
        qtbot.waitUntil(lambda: len(heard) >= 1, timeout=10_000)  # the first record arrived; the job waits at k == 1
        thread = worker._thread
        shiboken6.delete(view)  # the view and its worker go, the job still runs
        count = len(heard)
        gate.set()
        thread.join(10)
        assert not thread.is_alive()
        qtbot.wait(100)  # anything still queued for the deleted worker is dropped
        assert len(heard) == count and errors == []
    finally:
        threading.excepthook = previous
