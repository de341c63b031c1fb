"""The Acquire tab's state, without Qt: one rig running, at most one recording.

The tab is a thin view over this object (STYLE.md point 2). Everything slow (building a
rig, reopening a device, the recorder's start with its clock pre-roll) runs in one
background job thread; the view calls :meth:`RigSession.poll` from its timer, which
finishes jobs on the caller's thread, so the session's state only ever changes there.
Devices read in the acquisition's own threads and the recorder writes in its own:
nothing here blocks the GUI except the bounded wait of :meth:`shutdown`.
"""

from __future__ import annotations

import collections
import dataclasses
import logging
import shutil
import threading
import time
from pathlib import Path
from typing import Any, Callable

import numpy as np

from usdemo.acquire.acquisition import Acquisition, StreamStatus
from usdemo.acquire.recorder import Recorder, RecorderStatus
from usdemo.acquire.rig import Rig, RigConfig, simulated_config
from usdemo.errors import DeviceError, RecordingError, UsdemoError, describe
from usdemo.acquire.health import SESSION, SHORT_NAMES, STREAM_TITLES, Health, HealthTracker, lost_words
from usdemo.study import Study

log = logging.getLogger(__name__)


@dataclasses.dataclass(frozen=True)
class Notice:
    level: str  # "info", "warn", "error"
    text: str


@dataclasses.dataclass
class Snapshot:
    """What the tab shows on one status refresh."""

    streams: dict[str, StreamStatus | None]  # per configured stream; None when not running
    health: dict[str, Health]
    recorder: RecorderStatus | None  # while a recording is on
    free_bytes: int
    bytes_per_s: float = 0.0  # the data rate of this recording (or of the last one); 0 when not known yet

    @property
    def minutes_left(self) -> float | None:
        """Minutes of recording the free disk space holds at ``bytes_per_s`` (None when not known)."""
        return minutes_left(self.free_bytes, self.bytes_per_s)


ACQUIRE_TAB = "the Acquire tab"  # who needs the devices unless told otherwise (see set_needed)
RATE_AFTER_S = 2.0  # a recording's data rate is measured once it has run this long (a few file flushes)


def minutes_left(free_bytes: int, bytes_per_s: float) -> float | None:
    if free_bytes <= 0 or bytes_per_s <= 0:
        return None
    return free_bytes / bytes_per_s / 60.0


class _Job:
    def __init__(self, what: str, work: Callable[[], Any], done: Callable[[Any, BaseException | None], None]):
        self.what, self.work, self.done = what, work, done
        self.result: Any = None
        self.exc: BaseException | None = None
        self.thread = threading.Thread(target=self._run, name=f"usdemo-gui-job ({what})", daemon=True)

    def _run(self) -> None:
        try:
            self.result = self.work()
        except BaseException as exc:  # handed to the GUI thread by poll(), never lost
            self.exc = exc


class RigSession:
    """The rig, the acquisition and the recording behind the Acquire tab.

    ``build_rig`` turns a RigConfig into a Rig (``usdemo.rig.build_rig``: real drivers
    and simulated twins); it is handed in so this package never imports the simulation.
    """

    def __init__(self, study: Study, config: RigConfig | None = None, *, build_rig: Callable[[RigConfig], Rig]):
        self.study = study
        self._build_rig = build_rig
        self.config = config or simulated_config()
        self.rig: Rig | None = None
        self.acquisition: Acquisition | None = None
        self.state = "stopped"  # "starting", "running", "failed", "paused" (not needed now), "stopped"
        self._needed_by: set[str] = {ACQUIRE_TAB}  # who needs the devices now: see set_needed
        self._pause_reason = ""
        self.error = ""
        self.recorder: Recorder | None = None
        self.stopping = False
        self.markers = 0
        self.last_status: RecorderStatus | None = None  # the final status of the last recording
        self.trackers = {name: HealthTracker(name) for name in self.config.devices}
        self._job: _Job | None = None
        self._stop_when_started: str = ""
        self._notices: collections.deque[Notice] = collections.deque()
        self._free = (0.0, 0)
        self.bytes_per_s = 0.0  # measured on the running recording; kept after it for the next estimate

    # -- the background job ------------------------------------------------------------
    @property
    def busy(self) -> str:
        """What the session is doing in the background ("" when nothing)."""
        return self._job.what if self._job is not None else ""

    def _run_job(self, what: str, work, done) -> None:
        if self._job is not None:
            raise UsdemoError(f"busy {self._job.what}; wait a moment and try again")
        self._job = _Job(what, work, done)
        self._job.thread.start()

    def _finish_job(self, timeout: float | None = 0.0) -> None:
        job = self._job
        if job is None:
            return
        job.thread.join(timeout)
        if job.thread.is_alive():
            return
        self._job = None
        if job.exc is not None and not isinstance(job.exc, UsdemoError):
            log.error("%s failed", job.what, exc_info=job.exc)
        job.done(job.result, job.exc)

    def note(self, level: str, text: str) -> None:
        self._notices.append(Notice(level, text))

    def poll(self) -> list[Notice]:
        """Finish what completed in the background; return the notices since the last call."""
        self._finish_job()
        rec = self.recorder
        if rec is not None and rec.state == "stopped":
            self._recording_ended(rec)
        self._apply_needed()
        notices = list(self._notices)
        self._notices.clear()
        return notices

    # -- the rig ----------------------------------------------------------------------------
    def start(self, config: RigConfig | None = None) -> None:
        """(Re)build the rig, the given one or the current, and start reading every device."""
        if self.recorder is not None:
            raise UsdemoError("stop the recording before changing the rig")
        if self._job is not None:
            raise UsdemoError(f"busy {self._job.what}; wait a moment and try again")
        if config is not None:
            self.config = config
            self.trackers = {name: HealthTracker(name) for name in config.devices}
        old_acq, old_rig = self.acquisition, self.rig
        self.acquisition = self.rig = None
        self.state, self.error = "starting", ""
        cfg = self.config

        def work():
            _close(old_acq, old_rig)
            rig = self._build_rig(cfg)
            try:  # the rig file's ROI is where the editable one starts
                acq = Acquisition(rig.devices, truth=rig.truth, lag_ms=cfg.lag_ms(), roi=rig.roi)
                acq.start(skip_failed=True)
            except BaseException:
                rig.close()
                raise
            return rig, acq

        self._run_job(f"starting the {cfg.name}", work, self._started)

    def _started(self, result, exc) -> None:
        if exc is not None:
            self.state, self.error = "failed", describe(exc)
            self.note("error", f"the {self.config.name} did not start: {self.error}")
            return
        self.rig, self.acquisition = result
        self.state = "running"
        for tracker in self.trackers.values():
            tracker.reset()
        for name, why in self.acquisition.failed.items():
            self.note("error", f"{STREAM_TITLES.get(name, name)} did not connect: {why}")
        if not self.acquisition.failed:
            self.note("info", f"{self.config.name}: all devices running")

    # -- running only while needed ------------------------------------------------------------
    def set_needed(self, needed: bool, reason: str = "", by: str = ACQUIRE_TAB) -> None:
        """Whether ``by`` needs the devices now (the GUI: the Acquire tab is shown; the
        Model tab's live guidance is running).

        The devices run while anyone needs them. Needed by none, they stop (the simulated
        rig's renderer and twins with them) and the state is "paused", with ``reason`` in
        the notice; but never while a recording is on: then they stop once it has ended.
        Needed again, they start again. Applied at once, or as soon as the background job
        running now has finished (:meth:`poll`).
        """
        if needed:
            self._needed_by.add(by)
        else:
            self._needed_by.discard(by)
            self._pause_reason = reason
        self._apply_needed()

    @property
    def needed(self) -> bool:
        """Whether anyone needs the devices now (the Acquire tab shown, live guidance)."""
        return bool(self._needed_by)

    @property
    def needed_by(self) -> frozenset[str]:
        """Who needs the devices now (see :meth:`set_needed`)."""
        return frozenset(self._needed_by)

    def _apply_needed(self) -> None:
        if self._job is not None:
            return
        if self.needed and self.state == "paused":
            self.start()
        elif not self.needed and self.state == "running" and self.recorder is None:
            old_acq, old_rig = self.acquisition, self.rig
            self.acquisition = self.rig = None
            self.state = "paused"
            reason = self._pause_reason

            def done(_, exc):
                if exc is not None:
                    self.note("error", f"stopping the devices failed: {describe(exc)}")
                else:
                    self.note("info", f"{self.config.name}: devices stopped {reason}".rstrip())

            self._run_job("stopping the devices", lambda: _close(old_acq, old_rig), done)

    def reconnect(self, name: str) -> None:
        """Reopen one device (or connect one that failed) in the background."""
        if self.recorder is not None:
            raise DeviceError("stop the recording before reconnecting a device")
        acq = self.acquisition
        if acq is None:
            raise DeviceError("the rig is not running; start it first")
        self.trackers[name].reset()
        title = STREAM_TITLES.get(name, name)

        def done(_, exc):
            if exc is not None:
                self.note("error", f"{title}: reconnect failed: {describe(exc)}")
            else:
                self.note("info", f"{title}: reconnected")

        self._run_job(f"reconnecting {title}", lambda: acq.reconnect(name), done)

    def problems(self) -> list[str]:
        """Streams that would be missing from a recording started now, in words."""
        acq = self.acquisition
        if acq is None:
            return [STREAM_TITLES.get(n, n) for n in self.config.devices]
        status = acq.status()
        return [STREAM_TITLES.get(n, n) + (" (not connected)" if n not in status else " (disconnected)")
                for n in self.config.devices if n not in status or not status[n].connected]

    def set_roi(self, roi) -> bool:
        """Set the recorded ROI: True when it applies now, False when it waits for the recording's end."""
        if self.acquisition is None:
            raise DeviceError("the rig is not running; the ROI is set on the live video")
        return self.acquisition.set_roi(roi)

    def latest_frame(self) -> tuple[int, np.ndarray] | None:
        acq = self.acquisition
        return None if acq is None else acq.latest("video")

    def preview(self, name: str) -> tuple[np.ndarray, np.ndarray] | None:
        acq = self.acquisition
        if acq is None:
            return None
        worker = acq.workers.get(name)
        return None if worker is None else worker.preview.window()

    # -- recording ----------------------------------------------------------------------------
    @property
    def recording(self) -> bool:
        """A recording is starting, running or closing its file."""
        return self.recorder is not None

    def begin_recording(self, subject: str, operator: str = "", notes: str = "") -> Path:
        """Create a recording with a unique name in the study and start it in the background."""
        subject = (subject or "").strip()
        if not subject:
            raise RecordingError("enter the subject's pseudonym first (a pseudonym, never the patient's name)")
        if self.recorder is not None:
            raise RecordingError("a recording is already running; stop it first")
        acq = self.acquisition
        if self.state != "running" or acq is None or not acq.running:
            raise DeviceError("no device is running; start the rig (or reconnect a device) before recording")
        if self._job is not None:
            raise UsdemoError(f"busy {self._job.what}; wait a moment and try again")
        path = self.study.new_recording_path(subject)
        rec = Recorder(path, acquisition=acq, subject=subject, operator=operator.strip(), notes=notes.strip())
        self.recorder, self.stopping, self.markers, self._stop_when_started = rec, False, 0, ""
        self._run_job("starting the recording", rec.start, self._recording_started)
        return path

    def _recording_started(self, _, exc) -> None:
        rec = self.recorder
        if exc is not None:
            self.recorder = None
            self.note("error", f"the recording did not start: {describe(exc)}")
            return
        self.note("info", f"recording {rec.path.name}")
        if self._stop_when_started:
            rec.stop(self._stop_when_started)

    def stop_recording(self, reason: str = "stopped by user") -> None:
        """Ask the recorder to stop; it drains its queues and closes the file in its thread."""
        rec = self.recorder
        if rec is None:
            return
        self.stopping = True
        if rec.state == "recording":
            rec.stop(reason)
        else:  # still starting: stop as soon as it has
            self._stop_when_started = reason

    def marker(self, text: str = "") -> str:
        """Write a marker event into the recording; returns the text written."""
        rec = self.recorder
        if rec is None or rec.state != "recording" or self.stopping:
            raise RecordingError("markers go into a recording: press Record first")
        self.markers += 1
        text = text.strip() or f"marker {self.markers}"
        rec.marker(text)
        return text

    def _recording_ended(self, rec: Recorder) -> None:
        self.recorder, self.stopping = None, False
        status = self.last_status = rec.status()
        losses = [lost_words(n, st.dropped + st.queue_drops, True).replace("lost", f"{SHORT_NAMES.get(n, n)} lost", 1)
                  for n, st in status.streams.items() if st.dropped + st.queue_drops]
        text = (f"saved {rec.path.name} ({status.elapsed_s:.1f} s, {status.file_bytes / 1e6:.1f} MB; "
                f"{'; '.join(losses) if losses else 'nothing lost'}; {status.stop_reason})")
        if status.error:
            self.note("error", f"the recording stopped early: {status.error}; {rec.path.name} keeps what was written")
        else:
            self.note("info", text)

    # -- status ------------------------------------------------------------------------------
    def free_bytes(self) -> int:
        """Free space where recordings go, checked at most once a second."""
        now = time.monotonic()
        if now - self._free[0] > 1.0:
            try:
                self._free = (now, shutil.disk_usage(self.study.recordings_dir).free)
            except OSError:
                self._free = (now, 0)
        return self._free[1]

    def snapshot(self) -> Snapshot:
        rec_status = None
        rec = self.recorder
        scope = SESSION
        if rec is not None and rec.state == "recording":
            rec_status = rec.status()
            live = rec_status.streams  # counters of this recording, with the samples written
            scope = rec_status.path
            if rec_status.elapsed_s >= RATE_AFTER_S and rec_status.file_bytes > 0:
                self.bytes_per_s = rec_status.file_bytes / rec_status.elapsed_s
        elif self.acquisition is not None:
            live = self.acquisition.status()
        else:
            live = {}
        failed = self.acquisition.failed if self.acquisition is not None else {}
        streams = {name: live.get(name) for name in self.config.devices}
        health = {}
        for name, st in streams.items():
            if self.state == "starting":
                health[name] = Health("off", "STARTING", "opening the device")
            elif self.state == "paused":
                health[name] = Health("off", "PAUSED", "stopped while the Acquire tab is not shown")
            elif self.state == "failed":
                health[name] = Health("bad", "NOT RUNNING", "the rig did not start", self.error)
            else:
                health[name] = self.trackers[name].update(st, failed.get(name, ""), scope=scope)
        free = rec_status.free_bytes if rec_status is not None else self.free_bytes()
        return Snapshot(streams, health, rec_status, free, self.bytes_per_s)

    # -- the end ---------------------------------------------------------------------------------
    def shutdown(self, timeout_s: float = 15.0) -> bool:
        """Stop any recording (the file is closed properly), then the devices.

        Blocks for at most about ``timeout_s``; True when every file was closed.
        """
        deadline = time.monotonic() + timeout_s
        if self.recorder is not None:
            self.stop_recording("application closed")
        self._finish_job(timeout=max(0.1, deadline - time.monotonic()))
        closed = True
        rec = self.recorder
        if rec is not None:
            rec.stop("application closed")
            closed = rec.wait(max(0.1, deadline - time.monotonic()))
            if closed:
                self._recording_ended(rec)
            else:
                log.error("%s: the writer did not finish in %.0f s", rec.path, timeout_s)
        _close(self.acquisition, self.rig)
        self.acquisition = self.rig = None
        self.state = "stopped"
        return closed


def _close(acq: Acquisition | None, rig: Rig | None) -> None:
    if acq is not None:
        acq.stop()
    if rig is not None:
        rig.close()
