"""Guidance decisions in a process of their own, for the window's live guidance (no Qt).

A decision is mostly Python holding the GIL (the sampler's numpy, scipy's Rotation, the
accept rule); made in a thread of the window's process, it keeps the GUI thread and the
rig's device threads waiting for the GIL however few milliseconds each of them needs. So
the window decides in a worker process (multiprocessing, spawn: nothing of the window's
state, Qt included, is inherited) and keeps the rig and the drawing:

- the worker loads the guide with :func:`usdemo.guide.decision.load_guide` (the same
  sampler, N, bound, seed and margin as the view's), applies the thread policy of
  usdemo/guide/threads.py to its own torch, and says it is ready (with the image size
  the model takes, the threads it set and whether Qt is loaded in it: it is not);
- a request is (frame index, image, quat, wrench); the image is sent already resized to
  the model's input (:func:`usdemo.model.frames.resize_frame`, exactly as the scorer
  would resize it), kilobytes instead of a full frame;
- an answer (:class:`Answer`) is what the view draws (``decision_view``'s dict, the cloud
  raster in it) and the decision's JSON (``Decision.to_dict``), which OpenIGTLink sends;
- newest request wins: at most one request is in the worker; one submitted meanwhile
  waits in a single slot, a newer one replacing it (counted in ``dropped``), so nothing
  queues up however fast frames come or however slow the model is;
- :meth:`Decider.close` sets the stop flag, wakes the worker, joins it with a timeout and
  terminates (then kills) it only as the last resort; the worker also ends by itself when
  the window's process goes away (its pipe closes);
- a model that cannot load, a decision that fails, or a worker that dies leaves one line
  in ``error``.

:func:`guide_in_process` is the live loop of usdemo/guide/live.py over a Decider: it runs
in a thread of the window's process that only waits on the pipe, sends each proposal over
OpenIGTLink as it returns and hands the view the newest.
"""

from __future__ import annotations

import dataclasses
import logging
import multiprocessing
import os
import threading
import time
from pathlib import Path

from usdemo.errors import DeviceError, UsdemoError, describe
from usdemo.jobs import Progress, should_stop

log = logging.getLogger(__name__)

JOIN_S = 5.0  # close(): how long the worker may take to finish the decision it is making
LOAD_TIMEOUT_S = 300.0  # a VGG-16 file on a busy machine loads in well under this


class GuidanceProcessError(UsdemoError):
    """The guidance process could not load the model, failed a decision, or ended."""


@dataclasses.dataclass
class Answer:
    """One decision made in the worker."""

    request: int  # the request's number (Decider.submit's return)
    frame: int  # the frame index the request carried
    view: dict  # usdemo.guide.replay.decision_view of the decision (the candidate cloud's raster in it)
    decision: dict  # the decision's JSON (Decision.to_dict, without candidates)
    seconds: float  # the decision's own time in the worker
    pid: int  # the worker's process id
    round_trip_s: float = 0.0  # from the request leaving this process to the answer arriving


@dataclasses.dataclass(frozen=True)
class GuideOptions:
    """What the worker loads: load_guide's arguments and the thread policy's."""

    checkpoint: str
    sampler: str = "cem"
    n: int = 1000
    bound: object = None  # a usdemo.guide.geometry.Bound, or None for the default
    seed: int = 0
    margin: object = None  # a usdemo.guide.margin.MarginRule, or None for the default
    threads: int | None = None  # torch intra-op threads (None: the policy's count)
    rig_running: bool = True


def _one_line(text: str) -> str:
    return " ".join(str(text).split())


def _serve(conn, stop, options: GuideOptions) -> None:
    """The worker process: load the guide, then answer requests until stopped (module docstring)."""
    import signal
    import sys

    signal.signal(signal.SIGINT, signal.SIG_IGN)  # Ctrl+C in a terminal is the window's to handle
    try:
        from usdemo.guide.decision import load_guide
        from usdemo.guide.replay import decision_view
        from usdemo.guide.threads import apply_thread_policy

        threads = apply_thread_policy(options.threads, options.rig_running)
        guide = load_guide(options.checkpoint, options.sampler, options.n, options.bound, options.seed, options.margin)
    except Exception as exc:  # noqa: BLE001 - every failure becomes the one line the view shows
        if not isinstance(exc, UsdemoError):
            log.error("the guidance process could not load %s", options.checkpoint, exc_info=exc)
        _send(conn, ("failed", _one_line(describe(exc))))
        return
    image_size = getattr(guide.scorer, "image_size", None)
    _send(conn, ("ready", {"image_size": image_size, "threads": threads, "pid": os.getpid(),
                           "qt_loaded": any(m.startswith(("PySide6", "pyqtgraph")) for m in sys.modules)}))
    while not stop.is_set():
        try:
            if not conn.poll(0.2):
                continue
            message = conn.recv()
        except (EOFError, OSError):  # the window's process is gone
            return
        if message[0] == "stop":
            return
        _, request, frame, image, quat, wrench = message
        try:
            d = guide.decide(image, quat, wrench, frame=frame)
            answer = Answer(request, frame, decision_view(d), d.to_dict(), d.seconds, os.getpid())
        except Exception as exc:  # noqa: BLE001
            if not isinstance(exc, UsdemoError):
                log.error("a guidance decision failed", exc_info=exc)
            _send(conn, ("failed", _one_line(describe(exc))))
            return
        if not _send(conn, ("answer", answer)):
            return


def _send(conn, message) -> bool:
    try:
        conn.send(message)
        return True
    except (OSError, ValueError):  # the other end is gone, or this end was closed
        return False


class Decider:
    """The window's side of the guidance process (module docstring). Not thread-safe, except :meth:`close`."""

    def __init__(self, checkpoint: str | Path, sampler: str = "cem", n: int = 1000, bound=None, seed: int = 0,
                 margin=None, threads: int | None = None, rig_running: bool = True):
        self.options = GuideOptions(str(checkpoint), sampler, int(n), bound, int(seed), margin, threads, rig_running)
        self._ctx = multiprocessing.get_context("spawn")
        self.process = None
        self._conn = None
        self._stop = None
        self._lock = threading.Lock()  # close() may come from another thread than the requests
        self._send_lock = threading.Lock()  # one writer at a time on the pipe
        self._pid: int | None = None
        self.info: dict | None = None  # the worker's "ready" message
        self.error = ""  # one line: why there is no worker (any more)
        self._pending = None  # the request waiting for the worker to be free (newest wins)
        self._in_flight: tuple[int, float] | None = None  # (request number, sent at)
        self._requests = 0
        self.dropped = 0  # requests replaced by a newer one before the worker took them
        self.answered = 0
        self.closed = False

    # -- the worker's life ---------------------------------------------------------------------
    def start(self) -> None:
        """Spawn the worker (it then loads the model: :meth:`wait_ready`). Nothing happens once closed."""
        with self._lock:  # a close() from another thread waits for the process to exist, then ends it
            if self.process is not None:
                raise RuntimeError("the guidance process was started already; make a new Decider")
            if self.closed:
                return
            ours, theirs = self._ctx.Pipe(duplex=True)
            self._stop = self._ctx.Event()
            self.process = self._ctx.Process(target=_serve, args=(theirs, self._stop, self.options),
                                             name="usdemo guidance", daemon=True)
            self.process.start()
            self._pid = self.process.pid
            theirs.close()  # only the worker holds its end: when it dies, ours reads end-of-file
            self._conn = ours

    @property
    def ready(self) -> bool:
        return self.info is not None and not self.error and not self.closed

    @property
    def idle(self) -> bool:
        """Ready, and no request in the worker: a request submitted now goes at once."""
        return self.ready and self._in_flight is None

    @property
    def threads(self) -> int | None:
        return None if self.info is None else self.info["threads"]

    @property
    def pid(self) -> int | None:
        return self._pid

    def wait_ready(self, timeout: float = LOAD_TIMEOUT_S, stop=None) -> bool:
        """Wait (off the GUI thread) until the model is loaded; False if stopped first. Raises with the one line
        of a model that cannot load or a worker that ended."""
        end = time.monotonic() + timeout
        while not self.ready:
            self.poll(0.05)
            if self.error:
                raise GuidanceProcessError(self.error)
            if should_stop(stop) or self.closed:
                return False
            if time.monotonic() > end:
                raise GuidanceProcessError(f"the guidance process did not load the model within {timeout:g} s")
        return True

    def close(self, timeout: float = JOIN_S) -> None:
        """Stop the worker: the stop flag, a word on the pipe, a join; terminate, then kill, only if it will not end."""
        with self._lock:
            if self.closed:
                return
            self.closed = True
            process = self.process
        if process is None:
            return
        self._stop.set()
        if self._conn is not None:
            with self._send_lock:
                _send(self._conn, ("stop",))  # wakes it now rather than at its next look at the flag
        process.join(timeout)
        if process.is_alive():
            log.warning("the guidance process did not stop within %g s: terminating it", timeout)
            process.terminate()
            process.join(1.0)
        if process.is_alive():
            process.kill()
            process.join(1.0)
        if self._conn is not None:
            self._conn.close()
        if process.exitcode is not None:
            process.close()  # its sentinel and pipe descriptors

    def __enter__(self) -> Decider:
        if self.process is None:
            self.start()
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    # -- requests and answers --------------------------------------------------------------------
    def submit(self, frame: int, image, quat, wrench) -> int:
        """Ask for a decision on ``image`` (the ROI's full frame: it is resized here to the model's input);
        returns the request's number. Goes at once when the worker is free, else waits in the one slot."""
        from usdemo.model.frames import resize_frame

        self._requests += 1
        size = None if self.info is None else self.info["image_size"]
        if image is not None and size:
            image = resize_frame(image, int(size))
        request = ("decide", self._requests, int(frame), image, quat, wrench)
        if self._pending is not None:
            self.dropped += 1
        self._pending = request
        if self.idle:
            self._send_pending()
        return self._requests

    def poll(self, timeout: float = 0.0) -> Answer | None:
        """Take what the worker said (waiting up to ``timeout`` for something); the newest answer, or None."""
        if self._conn is None or self.closed or self.error:
            return None
        newest = None
        try:
            waiting = timeout
            while self._conn.poll(waiting):
                waiting = 0.0
                kind, value = self._conn.recv()
                if kind == "ready":
                    self.info = value
                    size = value["image_size"]
                    if self._pending is not None and size and self._pending[3] is not None:
                        from usdemo.model.frames import resize_frame

                        p = self._pending
                        self._pending = (*p[:3], resize_frame(p[3], int(size)), *p[4:])
                elif kind == "answer":
                    value.round_trip_s = time.monotonic() - self._in_flight[1] if self._in_flight else 0.0
                    self._in_flight = None
                    self.answered += 1
                    newest = value
                elif kind == "failed":
                    self.error = value
                    return newest
            self._check_alive()
        except (EOFError, OSError):
            self._check_alive(ended=True)
            return newest
        if self.idle and self._pending is not None:
            self._send_pending()
        return newest

    def _send_pending(self) -> None:
        request, self._pending = self._pending, None
        self._in_flight = (request[1], time.monotonic())
        with self._send_lock:
            sent = not self.closed and _send(self._conn, request)
        if not sent:
            self._check_alive(ended=True)

    def _check_alive(self, ended: bool = False) -> None:
        process = self.process
        if self.error or self.closed or process is None:
            return
        if ended:
            process.join(1.0)
        if process.exitcode is None and not ended:
            return
        code = process.exitcode
        how = (f"killed by signal {-code}" if code is not None and code < 0 else
               f"exit code {code}" if code is not None else "its pipe closed")
        self.error = f"the guidance process stopped unexpectedly ({how}); turn Live on again to restart it"


def guide_in_process(decider: Decider, acquisition, sender=None, decisions: int | None = None,
                     duration_s: float | None = None, max_rate_hz: float = 10.0, stop=None,
                     startup_timeout_s: float = 20.0, load_timeout_s: float = LOAD_TIMEOUT_S,
                     no_frames: str = "the rig: check the devices in the Acquire tab"):
    """The live loop (usdemo.guide.live.guide_acquisition's records and result) with the decisions made by
    ``decider``'s process; starts it if it is not started, closes it at the end.

    Each ``step`` record carries an :class:`Answer` as ``result`` and (the ROI image it was made on, the
    answer's decision_view) as ``detail``; the decision number is the request's frame index, from 0.
    """
    from usdemo.guide.live import LiveRun, newest_observation

    try:
        if decider.process is None:
            decider.start()
        yield Progress("prepare", message="loading the model in the guidance process")
        if not decider.wait_ready(load_timeout_s, stop):
            return LiveRun([], sender.sent if sender is not None else 0,
                           sender.address if sender is not None else None, 0)
        yield Progress("prepare", message="waiting for live frames")
        count, images, last_t = 0, {}, None
        t0 = time.monotonic()
        next_at = t0
        period = 1.0 / max(1e-3, max_rate_hz)
        while not (should_stop(stop) or decider.closed) and (duration_s is None or time.monotonic() - t0 < duration_s):
            if decisions is not None and count >= decisions:
                break
            now = time.monotonic()
            if decider.idle and now >= next_at:
                seen = newest_observation(acquisition, last_t)
                if seen is not None:
                    last_t, image, quat, wrench = seen
                    images = {decider.submit(count, image, quat, wrench): image}  # the one request in the worker
                    # On a grid of the cap's period, not from this request: waiting for a new frame now does not
                    # lower the rate below the cap; behind it (a slow model), the grid starts again from here.
                    next_at = max(next_at + period, now)
                elif not count and now - t0 > startup_timeout_s:
                    raise DeviceError(f"no frame, pose and force within {startup_timeout_s:g} s from {no_frames}")
            # Waiting on the pipe releases the GIL: while a decision is made, this thread costs nothing.
            answer = decider.poll(0.05 if not decider.idle else max(0.001, min(0.005, next_at - now)))
            if decider.error:
                raise GuidanceProcessError(decider.error)
            if answer is None:
                continue
            count += 1
            if sender is not None:
                sender.send(answer.decision)
            q_now, q_next = answer.view["q_current"], answer.view["q_proposed"]
            yield Progress("step", stage="live", step=count, steps=decisions or 0,
                           metrics={"q": q_now, "q_proposed": q_next}, message=f"Q {q_now:.2f} -> {q_next:.2f}",
                           result=answer, detail=(images.pop(answer.request, None), answer.view))
        result = LiveRun([], sender.sent if sender is not None else 0, sender.address if sender is not None else None,
                         count)
        yield Progress("done", result=result, message=f"{count} live proposals")
        return result
    finally:
        decider.close()
