"""The one job protocol: every long piece of work in usdemo has the same shape.

A *job* is a generator that yields :class:`Progress` records, checks a *stop flag*
between steps, and returns its result (``StopIteration.value``). Its last record has
``kind="done"`` or ``kind="stopped"`` with the result attached as ``result``.

Recording, simulation, video writing, training, evaluation, ablation and guidance are
all jobs. Two front ends drive them and nothing else:

- the CLI loops over the records with :func:`run_in_terminal` (a progress bar on a
  terminal, nothing when output is piped), and
- the GUI runs them off the GUI thread with ``usdemo.gui.worker.JobWorker`` and
  receives the records as queued signals.

So a job never prints and never touches Qt; the sentence that reports its result is
written once, in core, as the ``message`` of its last record.
"""

from __future__ import annotations

import dataclasses
import math
import sys
import threading
from typing import Any, Callable, Generator, TypeVar

R = TypeVar("R")

#: A job: yields Progress records, returns its result.
Job = Generator["Progress", None, R]

#: Record kinds. "done" and "stopped" end a job; the rest report on the way.
KINDS = ("prepare", "load", "step", "epoch", "eval", "run", "status", "done", "stopped")
FINAL_KINDS = ("done", "stopped")


@dataclasses.dataclass
class Progress:
    """One progress record of a job.

    ``step``/``steps`` count work within the current stage (``steps=0``: unknown total);
    ``epoch``/``epochs`` count passes where a job has them (training).
    """

    kind: str
    stage: str = ""  # what part of the job this is ("warm", "joint", "eval", a run label, a stream)
    epoch: int = 0  # 1-based within the stage
    epochs: int = 0
    step: int = 0  # 1-based within the epoch (or items done)
    steps: int = 0
    loss: float = math.nan
    metrics: dict = dataclasses.field(default_factory=dict)
    message: str = ""
    result: Any = None
    detail: Any = None  # the job's own live state, for views that show more than a bar (a RecorderStatus)

    @property
    def final(self) -> bool:
        return self.kind in FINAL_KINDS

    @property
    def fraction(self) -> float | None:
        """Share of the current stage done, or None when the total is unknown."""
        if self.steps <= 0:
            return None
        return min(1.0, max(0.0, self.step / self.steps))


class StopFlag:
    """A thread-safe stop request that a job polls (a threading.Event with a reason)."""

    def __init__(self) -> None:
        self._event = threading.Event()
        self.reason = ""

    def set(self, reason: str = "") -> None:
        self.reason = reason or self.reason
        self._event.set()

    def is_set(self) -> bool:
        return self._event.is_set()

    def wait(self, timeout: float | None = None) -> bool:
        return self._event.wait(timeout)


def should_stop(stop) -> bool:
    """``stop`` is None, a callable returning True to stop, a StopFlag or a threading.Event."""
    if stop is None:
        return False
    is_set = getattr(stop, "is_set", None)
    if is_set is not None:
        return bool(is_set())
    return bool(stop())


def run_to_end(job: Generator[Progress, None, R], on_progress: Callable[[Progress], None] | None = None) -> R:
    """Drive a job to its end and return its result (for scripts and tests)."""
    while True:
        try:
            event = next(job)
        except StopIteration as end:
            return end.value
        if on_progress is not None:
            on_progress(event)


def run_in_terminal(job: Generator[Progress, None, R], desc: str = "", unit: str = "it",
                    stream=None, on_progress: Callable[[Progress], None] | None = None,
                    kinds: tuple[str, ...] | None = None) -> R:
    """Drive a job with a tqdm progress bar on a terminal (none when not a tty).

    One bar per stage; its total follows ``steps``; ``kinds`` limits the bars to records
    of those kinds (the others only reach ``on_progress``). Returns the job's result. A
    KeyboardInterrupt closes the generator (so its ``finally`` blocks run) and is re-raised.
    """
    from tqdm import tqdm

    stream = sys.stderr if stream is None else stream
    show = bool(getattr(stream, "isatty", lambda: False)())
    bar = None
    bar_key = None
    try:
        while True:
            try:
                event = next(job)
            except StopIteration as end:
                return end.value
            if on_progress is not None:
                on_progress(event)
            if not show or event.final or (kinds is not None and event.kind not in kinds):
                continue
            key = (event.stage, event.epoch, event.kind)
            if key != bar_key:
                if bar is not None:
                    bar.close()
                label = " ".join(x for x in (desc, event.stage,
                                             f"{event.epoch}/{event.epochs}" if event.epochs else "") if x)
                bar = tqdm(total=event.steps or None, desc=label or None, unit=unit, file=stream, leave=False)
                bar_key = key
            bar.total = event.steps or None
            bar.n = event.step
            if event.message:
                bar.set_postfix_str(event.message, refresh=False)
            bar.refresh()
    except KeyboardInterrupt:
        job.close()
        raise
    finally:
        if bar is not None:
            bar.close()
