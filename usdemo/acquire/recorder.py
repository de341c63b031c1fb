"""The recorder: one writer over a running acquisition, HDF5 format v1.

Crash safety comes from the format's SWMR mode: every dataset exists before the first
sample, and the writer flushes once the oldest unwritten sample was *acquired*
``flush_interval_s`` (0.25 s) ago, however long it waited in a queue, so a recording
killed at any moment keeps what was acquired more than ``flush_interval_s`` + one write
cycle + the flush itself before the kill (measured under load in docs/acquisition.md).

The recorder never blocks a device: when the writer falls behind, a stream's queue fills
and further samples of that stream are dropped *and counted* (``queue_drops``), never
silently lost (:mod:`usdemo.acquire.acquisition`). The live :class:`RecorderStatus` is
what the CLI status line and the GUI show; :meth:`Recorder.run` is the recording as a job
(usdemo.jobs).
"""

from __future__ import annotations

import collections
import dataclasses
import errno
import logging
import shutil
import threading
import time
from collections.abc import Callable
from pathlib import Path

import numpy as np

from usdemo.acquire.acquisition import Acquisition, StreamStatus, _Stamped, _StreamWorker
from usdemo.acquire.device import Device, Sample
from usdemo.errors import RecordingError
from usdemo.jobs import Job, Progress, should_stop
from usdemo.recording.schema import DEVICE_T_MISSING
from usdemo.recording.writer import DiskFullError

__all__ = ["Acquisition", "Recorder", "RecorderStatus", "StreamStatus"]

log = logging.getLogger(__name__)

MIN_FREE_BYTES = 512 * 1024**2  # stop before the disk is full, with room to close the file
WRITE_PERIOD_S = 0.02  # how often the writer drains the queues
# Frames waiting for the compression threads, in seconds of video: past this, new frames
# are dropped (and counted) rather than letting the flush wait on a backlog while the
# pose and force queues fill: on an overloaded machine video gives way first.
MAX_ENCODE_BACKLOG_S = 0.5
_INTEGER_CLOCK_UNITS = ("us", "ns", "seq")  # device clocks that count whole ticks (usdemo.acquire.clock)


def _integer_clock(device_clock: str | None) -> bool:
    return bool(device_clock) and str(device_clock).split("_")[0] in _INTEGER_CLOCK_UNITS
PREROLL_S = 2.0  # devices stream this long before t=0 so clock fits are past their warm-up at the start


@dataclasses.dataclass
class RecorderStatus:
    state: str  # "idle", "recording", "stopped"
    path: str
    elapsed_s: float
    file_bytes: int
    free_bytes: int
    streams: dict[str, StreamStatus]
    stop_reason: str = ""
    error: str = ""

    def line(self) -> str:
        """One terminal line: rates, drops, clock offsets."""
        parts = [f"{self.elapsed_s:6.1f}s {self.file_bytes / 1e6:7.1f} MB"]
        for s in self.streams.values():
            flag = "" if s.connected else " DISCONNECTED"
            lost = s.dropped + s.queue_drops
            parts.append(
                f"{s.name} {s.rate_hz:6.1f}/{s.nominal_rate_hz:g}Hz drop {lost} clk {s.clock_offset_ms:+.2f}ms{flag}"
            )
        return " | ".join(parts)

    def summary(self) -> str:
        """What a finished recording holds, per stream: the lines the CLI prints at the end."""
        lines = [f"stopped ({self.stop_reason}) after {self.elapsed_s:.1f} s; {self.path} {self.file_bytes / 1e6:.1f} MB"]
        for s in self.streams.values():
            lost = s.dropped + s.queue_drops
            extra = f", {s.crc_errors} CRC errors" if s.crc_errors else ""
            extra += f", {s.reconnects} reconnects" if s.reconnects else ""
            lines.append(f"  {s.name:<6} {s.written:>8} written of {s.received:>8} received, {lost} lost{extra}  [{s.source}]")
        return "\n".join(lines)


class Recorder:
    """Record a running :class:`Acquisition` (or a dict of devices) into one new HDF5 file.

    Given ``devices`` (stream name -> unopened Device), the recorder runs its own
    acquisition and closes the devices at the end (the CLI). Given ``acquisition``, it
    attaches to one that is already running and leaves it running (the GUI).
    ``truth`` (simulated rigs): per stream, a sample's true acquisition time on the host
    clock, stored as ``/sim/<stream>/true_t_ns``. ``lag_ms`` (temporal calibration, per
    stream) is subtracted from that stream's times.
    """

    def __init__(self, path: str | Path, devices: dict[str, Device] | None = None, *, subject: str,
                 acquisition: Acquisition | None = None, operator: str = "", notes: str = "",
                 truth: dict[str, Callable[[Sample], int]] | None = None, lag_ms: dict[str, float] | None = None,
                 roi=None, flush_interval_s: float = 0.25, queue_s: float = 4.0,
                 min_free_bytes: int = MIN_FREE_BYTES, preroll_s: float = PREROLL_S,
                 compression: str = "default", extra_attrs: dict | None = None,
                 compress_threads: int | None = None):
        self.path = Path(path)
        if self.path.exists():
            raise RecordingError(f"{self.path}: already exists; a recording is never overwritten, choose a new name")
        if not self.path.parent.is_dir():
            raise RecordingError(f"{self.path}: folder {self.path.parent} does not exist; create it first")
        if not subject or not str(subject).strip():
            raise RecordingError("a subject pseudonym is required (never the patient's name)")
        if (devices is None) == (acquisition is None):
            raise ValueError("give either devices or a running acquisition")
        self._owns_acquisition = acquisition is None
        self.acquisition = acquisition or Acquisition(devices, truth=truth, lag_ms=lag_ms, roi=roi, queue_s=queue_s)
        self.meta = {"subject": str(subject).strip(), "operator": operator, "notes": notes}
        self.flush_interval_s = flush_interval_s
        self.min_free_bytes = min_free_bytes
        self.preroll_s = preroll_s
        self.compression = compression
        self.compress_threads = compress_threads  # None: a few threads; 0: inside h5py's write (RecordingWriter)
        self.extra_attrs = extra_attrs or {}
        self._writer = None
        self._writer_thread: threading.Thread | None = None
        self._stop = threading.Event()
        self._markers: collections.deque = collections.deque()
        self._state = "idle"
        self._stop_reason = ""
        self._error = ""
        self._t0_ns = 0
        self._written: dict[str, int] = {}
        self._last_drop_event: dict[str, int] = {}
        self._roi = None
        self._base: dict[str, dict] = {}
        self._free_bytes = shutil.disk_usage(self.path.parent).free

    @property
    def state(self) -> str:
        return self._state

    # -- control -------------------------------------------------------------------
    def start(self) -> None:
        """Start the devices if needed, create the file and start writing."""
        from usdemo.recording import RecordingWriter

        free = shutil.disk_usage(self.path.parent).free
        if free < 2 * self.min_free_bytes:
            raise RecordingError(
                f"{self.path.parent}: only {free / 1e9:.2f} GB free; need at least "
                f"{2 * self.min_free_bytes / 1e9:.1f} GB to record, free some space or record elsewhere"
            )
        acq = self.acquisition
        if not acq.running:
            acq.start()
        # Let clock fits warm up so the first second is stamped as well as the rest.
        warm = self.preroll_s - (time.monotonic_ns() - acq.started_ns) * 1e-9
        if warm > 0:
            time.sleep(warm)
        self._roi = acq.roi.hold()
        streams, frame_shape = {}, None
        for name, info in acq.infos.items():
            clock_attrs = {"device_clock": info.device_clock or ""}
            if info.device_clock_hz:
                clock_attrs["device_clock_hz"] = float(info.device_clock_hz)
            if info.device_clock_wrap:
                clock_attrs["device_clock_wrap"] = int(info.device_clock_wrap)
            streams[name] = {"nominal_rate_hz": float(info.nominal_rate_hz), "source": info.source, "units": info.units,
                             "has_recv": True, "has_device_t": info.device_clock is not None, "has_seq": True,
                             "device_t_dtype": "int64" if _integer_clock(info.device_clock) else "float64",
                             "attrs": clock_attrs}
            if name == "video":
                frame_shape = tuple(acq.roi.shape()[:2])
        attrs = dict(self.extra_attrs)
        attrs["rig"] = "; ".join(f"{n}={i.source}" for n, i in acq.infos.items())
        if self._roi is not None:
            attrs["video_roi_xywh"] = list(self._roi)
        if acq.lag_ms:
            attrs["temporal_calibration_ms"] = repr(dict(acq.lag_ms))
        # Counters in the file and the status count this recording only, not the preview
        # before it: the baseline is taken before t0, and only samples stamped and received
        # from t0 on are written, so every loss between two written samples was counted
        # after the baseline (a device counts a loss when it delivers the sample after it).
        # Taken after the writer opened, frames delivered during its creation would reach
        # the file with their losses left out of the count.
        self._base = {name: w.device.stats.as_dict() for name, w in acq.workers.items()}
        self._t0_ns = time.monotonic_ns()
        try:
            self._writer = RecordingWriter(
                self.path, subject=self.meta["subject"], operator=self.meta["operator"], notes=self.meta["notes"],
                frame_shape=frame_shape, streams=streams, sim=bool(acq.truth), compression=self.compression,
                truth_streams=[n for n in acq.truth if n in streams],  # a mixed rig: truth for the twins' streams only
                swmr=True, flush_interval_s=self.flush_interval_s, t0_monotonic_ns=self._t0_ns,
                t0_utc_ns=time.time_ns(), extra_attrs=attrs, compress_threads=self.compress_threads,
                age_from_sample_time=True,  # flush by the samples' age: what a crash loses is bounded in time
            )  # fmt: skip
        except BaseException:
            acq.roi.release()
            if self._owns_acquisition:
                acq.stop()
            raise
        self._written = {name: 0 for name in acq.workers}
        for w in acq.workers.values():
            w.queue.drain()
            w.queue_drops = 0
            w.backlog_drops = 0
            w.recording = True
        self._writer.event(0, "start", attrs["rig"][:200])
        for name, info in acq.infos.items():
            for warning in info.warnings:
                self._writer.event(0, "warning", f"{name}: {warning}"[:200])
        self._state = "recording"
        self._writer_thread = threading.Thread(target=self._write_loop, name="usdemo-writer", daemon=True)
        self._writer_thread.start()

    def marker(self, text: str = "") -> None:
        """Write a marker event at the current time."""
        self._markers.append((time.monotonic_ns(), text))

    def stop(self, reason: str = "stopped by user") -> None:
        if not self._stop_reason:
            self._stop_reason = reason
        self._stop.set()

    def wait(self, timeout: float | None = None) -> bool:
        """Wait until the writer has closed the file; True when it has."""
        if self._writer_thread is None:
            return True
        self._writer_thread.join(timeout)
        return not self._writer_thread.is_alive()

    def run(self, duration_s: float | None = None, status_interval_s: float = 0.5, stop=None) -> Job[RecorderStatus]:
        """The recording as a job: start, report every ``status_interval_s``, stop cleanly.

        Each record carries the live :class:`RecorderStatus` as ``detail`` and its
        :meth:`~RecorderStatus.line` as ``message``; the last one (``done`` when the
        duration was reached, ``stopped`` otherwise) carries the final status as
        ``result`` and its :meth:`~RecorderStatus.summary` as ``message``. ``stop`` is a
        StopFlag, an Event or a callable (usdemo.jobs.should_stop).
        """
        steps = int(round(duration_s * 1000)) if duration_s else 0  # ms, so a bar can show the share
        self.start()
        try:
            while self._state == "recording":
                if should_stop(stop):
                    self.stop("stopped by user")
                if duration_s is not None and self.elapsed_s() >= duration_s:
                    self.stop("duration reached")
                if self._stop.wait(status_interval_s):
                    break
                status = self.status()
                yield Progress("status", stage="record", step=min(int(status.elapsed_s * 1000), steps) if steps else 0,
                               steps=steps, message=status.line(), detail=status)
        finally:
            self.stop(self._stop_reason or "stopped")
            self.wait()
        final = self.status()
        kind = "done" if final.stop_reason == "duration reached" and not final.error else "stopped"
        yield Progress(kind, stage="record", step=steps, steps=steps, message=final.summary(), detail=final, result=final)
        return final

    # -- status -------------------------------------------------------------------------
    def elapsed_s(self) -> float:
        return (time.monotonic_ns() - self._t0_ns) * 1e-9 if self._t0_ns else 0.0

    def elapsed_ns(self) -> int:
        return time.monotonic_ns() - self._t0_ns

    def status(self) -> RecorderStatus:
        streams = self._final_streams if self._state == "stopped" else self._relative(self.acquisition.status(self._written))
        try:
            size = self.path.stat().st_size
        except OSError:
            size = 0
        elapsed = self._final_elapsed if self._state == "stopped" else self.elapsed_s()
        return RecorderStatus(self._state, str(self.path), elapsed, size, self._free_bytes, streams,
                              self._stop_reason, self._error)

    # -- the writer -----------------------------------------------------------------------
    def _write_loop(self) -> None:
        acq = self.acquisition
        last_disk_check = 0.0
        connected = {name: True for name in acq.workers}
        upstream = {name: 0 for name in acq.workers}
        ok = True
        try:
            while True:
                stopping = self._stop.is_set()
                if stopping:
                    for w in acq.workers.values():
                        w.recording = False  # from here on nothing new is queued; drain the rest
                for name, w in acq.workers.items():
                    self._write_batch(name, w, w.queue.drain())
                    self._note_changes(name, w, w.device.stats.as_dict(), connected, upstream)
                while self._markers:
                    t, text = self._markers.popleft()
                    self._writer.event(t - self._t0_ns, "marker", text[:200])
                self._writer.maybe_flush()  # keeps the flush interval (the crash-loss bound) when a stream goes quiet
                mono = time.monotonic()
                if mono - last_disk_check > 1.0:
                    last_disk_check = mono
                    self._check_disk()
                if stopping:
                    break
                time.sleep(WRITE_PERIOD_S)
        except DiskFullError as exc:
            # The writer stopped at its free-space reserve (or hit ENOSPC): the file is valid.
            ok = "room" if getattr(self._writer, "_stopped_with_room", False) else False
            self._error = str(exc)
            self._stop_reason = "disk full"
            log.error("%s", exc)
        except (OSError, RecordingError) as exc:
            ok = False
            self._error = f"write failed: {exc}"
            full = getattr(exc, "errno", None) == errno.ENOSPC or "space" in str(exc).lower()
            self._stop_reason = "disk full" if full else "write error"
            log.error("%s: %s", self.path, self._error)
        except Exception as exc:
            ok = False
            self._error = f"{type(exc).__name__}: {exc}"
            self._stop_reason = self._stop_reason or "internal error"
            log.exception("%s: writer failed", self.path)
        self._finish(ok)

    def _write_batch(self, name: str, w: _StreamWorker, stamped: list[_Stamped]) -> None:
        t0 = self._t0_ns
        stamped = [s for s in stamped if s.t_host_ns >= t0 and s.sample.recv_ns >= t0]
        if not stamped:
            return
        if name == "video" and self._writer.encode_backlog() > max(8, MAX_ENCODE_BACKLOG_S * w.info.nominal_rate_hz):
            w.backlog_drops += len(stamped)
            return
        samples = [s.sample for s in stamped]
        if name == "video":
            roi = self._roi
            if roi is not None:
                x, y, rw, rh = roi
                data = np.stack([s.data[y:y + rh, x:x + rw] for s in samples])
            else:
                data = np.stack([s.data for s in samples])
        else:
            data = np.stack([s.data for s in samples])
        t_ns = np.fromiter((s.t_host_ns - self._t0_ns for s in stamped), dtype=np.int64, count=len(stamped))
        recv = np.fromiter((s.recv_ns - self._t0_ns for s in samples), dtype=np.int64, count=len(samples))
        device_t = None
        if w.info.device_clock is not None:
            if _integer_clock(w.info.device_clock):  # exact: ns since 1970 need 61 bits, a float64 has 53
                device_t = np.array([DEVICE_T_MISSING if s.device_t is None else int(s.device_t) for s in samples],
                                    dtype=np.int64)
            else:
                device_t = np.array([np.nan if s.device_t is None else float(s.device_t) for s in samples])
        seq = np.array([-1 if s.seq is None else int(s.seq) for s in samples], dtype=np.int64)
        true_t = None
        if w.truth is not None:
            true_t = np.fromiter((w.truth(s) - self._t0_ns for s in samples), dtype=np.int64, count=len(samples))
        # np.stack made ``data`` afresh: hand it over without another copy
        self._writer.append(name, data, t_ns, recv_ns=recv, device_t=device_t, seq=seq, true_t_ns=true_t, copy=False)
        self._written[name] += len(samples)

    _RELATIVE = ("received", "dropped", "gaps", "duplicates", "reordered", "crc_errors", "resyncs", "reconnects")

    def _relative(self, streams: dict[str, StreamStatus]) -> dict[str, StreamStatus]:
        for name, st in streams.items():
            base = self._base.get(name, {})
            for key in ("received", "dropped", "gaps", "crc_errors", "reconnects"):
                setattr(st, key, getattr(st, key) - int(base.get(key, 0)))
        return streams

    def _note_changes(self, name, w, stats, connected, upstream) -> None:
        now = self.elapsed_ns()
        base = self._base.get(name, {})
        stats = dict(stats)
        for key in self._RELATIVE:
            stats[key] = int(stats[key]) - int(base.get(key, 0))
        if bool(stats["connected"]) != connected[name]:
            connected[name] = bool(stats["connected"])
            kind = "reconnect" if connected[name] else "disconnect"
            self._writer.event(now, kind, f"{name}: {stats['last_error']}"[:200])
        lost = stats["dropped"] + w.queue_drops + w.backlog_drops
        # one drop event per stream per second at most: a lossy link must not flood /events
        if lost > upstream[name] and now - self._last_drop_event.get(name, -(10**18)) >= 1_000_000_000:
            self._writer.event(now, "drop", f"{name}: {lost - upstream[name]} samples lost ({lost} in all)")
            upstream[name] = lost
            self._last_drop_event[name] = now
        counters = {k: int(stats[k]) for k in ("received", "dropped", "gaps", "duplicates", "reordered",
                                                "crc_errors", "resyncs", "reconnects")}
        counters["dropped"] += w.queue_drops + w.backlog_drops
        self._writer.set_counters(name, counters)

    def _check_disk(self) -> None:
        self._free_bytes = shutil.disk_usage(self.path.parent).free
        if self._free_bytes < self.min_free_bytes and not self._stop.is_set():
            self._writer.event(self.elapsed_ns(), "disk_low", f"{self._free_bytes / 1e6:.0f} MB free: stopping")
            self.stop("disk almost full")

    def _finish(self, ok) -> None:
        """Close the file: ``ok`` True (normal stop), "room" (stopped at the disk reserve:
        close properly), False (a write failed: keep the last flushed state)."""
        acq = self.acquisition
        for w in acq.workers.values():
            w.recording = False
        self._final_streams = self._relative(acq.status(self._written))
        self._final_elapsed = self.elapsed_s()
        writer = self._writer
        try:
            if ok is True:
                writer.event(self.elapsed_ns(), "stop", self._stop_reason[:200])
                writer.close()
            elif ok == "room":
                writer.close()
            else:
                writer.abort()  # the file keeps its last flushed state
        except Exception as exc:
            self._error = self._error or f"close failed: {exc}"
            log.error("%s: closing failed: %s", self.path, exc)
            writer.abort()
        finally:
            acq.roi.release()
            if self._owns_acquisition:
                acq.stop()
            self._state = "stopped"
