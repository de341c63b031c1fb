"""Runs any job (usdemo.jobs) off the GUI thread and reports it through queued signals.

A :class:`JobWorker` takes a function that makes the job from a stop flag, runs the
generator in a thread of its own and re-emits what it yields in the GUI thread:
``progress(Progress)`` for every record, then exactly one of ``finished(result)`` or
``failed(message)`` (the one-line message a user sees; a bug's traceback goes to the
log). The thread hands them over through usdemo.gui.relay (never a signal of this object,
which its view may delete meanwhile). :meth:`detach` makes it silent from then on; :meth:`stop` asks the job to stop at its next step (it then finishes with what it
did); :meth:`close` stops it and waits for the thread, for a tab that is closing.
"""

from __future__ import annotations

import logging
import threading
from typing import Any, Callable

from PySide6.QtCore import QObject, Signal

from usdemo.errors import UsdemoError, describe
from usdemo.gui.relay import call_in_gui, relay
from usdemo.jobs import Job, StopFlag

log = logging.getLogger(__name__)


class JobWorker(QObject):
    progress = Signal(object)  # a usdemo.jobs.Progress record
    finished = Signal(object)  # the job's result
    failed = Signal(str)  # the one line a user sees

    def __init__(self, make_job: Callable[[StopFlag], Job], name: str = "job", parent: QObject | None = None,
                 newest_step_only: bool = False):
        super().__init__(parent)
        # newest_step_only: "step" records are not sent at all but kept in one slot, the newest
        # replacing the last, for the view to take (take_step) when it is ready to draw. A job
        # faster than the GUI thread's handling of its records would otherwise keep the GUI
        # thread's event queue from ever emptying: paints still happen, input and timers wait.
        self.newest_step_only = newest_step_only
        self._slot_lock = threading.Lock()
        self._slot = None
        self.steps_replaced = 0  # step records never delivered because a newer one took their place
        self._make_job = make_job
        self.name = name
        self.stop_flag = StopFlag()
        self._thread: threading.Thread | None = None
        self._detached = False
        relay()  # made in the GUI thread before any job thread posts through it

    @property
    def running(self) -> bool:
        return self._thread is not None and self._thread.is_alive()

    def start(self) -> None:
        if self._thread is not None:
            raise RuntimeError(f"the {self.name} worker was started already; make a new one")
        self._thread = threading.Thread(target=self._run, name=f"usdemo-{self.name}", daemon=True)
        self._thread.start()

    def stop(self, reason: str = "stopped by user") -> None:
        """Ask the job to stop at its next step; it then finishes with what it did."""
        self.stop_flag.set(reason)

    def take_step(self):
        """With ``newest_step_only``: the newest step record not taken yet, or None."""
        with self._slot_lock:
            record, self._slot = self._slot, None
        return record

    def detach(self) -> None:
        """Deliver nothing more: a view that has moved on to another job must not hear this one end."""
        self._detached = True
        self.stop("no longer wanted")

    def close(self, timeout: float | None = 10.0) -> bool:
        """Stop the job and wait for its thread; True when it has ended."""
        self.stop()
        if self._thread is None:
            return True
        self._thread.join(timeout)
        return not self._thread.is_alive()

    def _run(self) -> None:
        try:
            job = self._make_job(self.stop_flag)
            while True:
                try:
                    record = next(job)
                except StopIteration as end:
                    result: Any = end.value
                    break
                if self.newest_step_only and record.kind == "step":
                    with self._slot_lock:
                        self.steps_replaced += self._slot is not None
                        self._slot = record
                    continue
                call_in_gui(self, self._deliver, "progress", record)
        except Exception as exc:
            if not isinstance(exc, UsdemoError):
                log.error("the %s failed", self.name, exc_info=exc)
            call_in_gui(self, self._deliver, "failed", describe(exc))
            return
        call_in_gui(self, self._deliver, "finished", result)

    def _deliver(self, what: str, value: object) -> None:
        if self._detached:
            return
        {"progress": self.progress, "finished": self.finished, "failed": self.failed}[what].emit(value)
