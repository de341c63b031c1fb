"""The recorder: one reader thread per device, bounded queues, one writer, HDF5 format v1.

Crash safety comes from the format's SWMR mode: every dataset exists before the first
sample, and the writer flushes every ``flush_interval_s`` (0.25 s), so a recording killed
at any moment keeps everything acquired more than ``flush_interval_s`` + one write cycle
before the kill (well under the 1 s promised in docs/acquisition.md).

The recorder never blocks a device: when the writer falls behind, a stream's queue fills
and further samples of that stream are dropped *and counted* (``queue_drops``), never
silently lost. The live :class:`RecorderStatus` is what the CLI status line and the GUI
show.
"""

from __future__ import annotations

import collections
import dataclasses
import errno
import logging
import shutil
import threading
import time
from collections.abc import Callable, Iterator
from pathlib import Path

import numpy as np

from usdemo.acquire.clock import TimeMapper, mapper_for
from usdemo.acquire.device import Device, DeviceInfo, Sample
from usdemo.errors import DeviceError, RecordingError
from usdemo.recording.schema import DEVICE_T_MISSING
from usdemo.recording.writer import DiskFullError

log = logging.getLogger(__name__)

MIN_FREE_BYTES = 512 * 1024**2  # stop before the disk is full, with room to close the file
WRITE_PERIOD_S = 0.02  # how often the writer drains the queues
# Frames waiting for the compression threads, in seconds of video: past this, new frames
# are dropped (and counted) rather than letting the flush wait on a backlog while the
# pose and force queues fill: on an overloaded machine video gives way first.
MAX_ENCODE_BACKLOG_S = 0.5
PREROLL_S = 2.0  # devices stream this long before t=0 so clock fits are past their warm-up at the start
_INTEGER_CLOCK_UNITS = ("us", "ns", "seq")  # device clocks that count whole ticks (usdemo.acquire.clock)


def _integer_clock(device_clock: str | None) -> bool:
    return bool(device_clock) and str(device_clock).split("_")[0] in _INTEGER_CLOCK_UNITS


@dataclasses.dataclass
class StreamStatus:
    name: str
    source: str = ""
    connected: bool = False
    received: int = 0
    written: int = 0
    dropped: int = 0  # lost upstream (device/transport): sequence or period gaps
    queue_drops: int = 0  # lost here because the writer fell behind (should stay 0)
    gaps: int = 0
    crc_errors: int = 0
    reconnects: int = 0
    rate_hz: float = 0.0  # achieved over the last few seconds
    nominal_rate_hz: float = 0.0
    clock_offset_ms: float = 0.0
    clock_drift_ppm: float = 0.0
    clock_ok: bool = False
    last_error: str = ""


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


class _SampleQueue:
    """A bounded FIFO of sample batches, bounded by sample count; never blocks the producer."""

    def __init__(self, capacity: int):
        self.capacity = max(1, capacity)
        self._items: collections.deque = collections.deque()
        self._count = 0
        self._lock = threading.Lock()

    def put(self, batch: list) -> int:
        """Queue what fits; return how many samples did not fit (dropped)."""
        with self._lock:
            room = self.capacity - self._count
            keep = batch[: max(room, 0)]
            if keep:
                self._items.append(keep)
                self._count += len(keep)
            return len(batch) - len(keep)

    def drain(self) -> list:
        with self._lock:
            items, self._items, self._count = self._items, collections.deque(), 0
        return [s for batch in items for s in batch]


@dataclasses.dataclass
class _Stamped:
    sample: Sample
    t_host_ns: int  # corrected time on the host monotonic clock


class _Preview:
    """What a view shows of a stream: the newest frame, or the last seconds of samples.

    Written by the reader thread, read by the GUI timer; a view may skip frames under
    load, the recorder never does (it has its own queue).
    """

    def __init__(self, rate_hz: float, seconds: float):
        self.capacity = max(16, int(rate_hz * seconds * 1.2))
        self._lock = threading.Lock()
        self._t = np.zeros(self.capacity, dtype=np.int64)
        self._data: np.ndarray | None = None
        self._n = 0  # samples pushed in all
        self.latest: tuple[int, np.ndarray] | None = None  # (t_host_ns, data) of the newest sample

    def push(self, stamped: list[_Stamped]) -> None:
        last = stamped[-1]
        self.latest = (last.t_host_ns, last.sample.data)
        if last.sample.data.ndim > 1:
            return  # frames: only the newest one is kept for the view
        with self._lock:
            if self._data is None:
                self._data = np.zeros((self.capacity,) + last.sample.data.shape, dtype=np.float32)
            for s in stamped[-self.capacity:]:
                i = self._n % self.capacity
                self._t[i] = s.t_host_ns
                self._data[i] = s.sample.data
                self._n += 1

    def window(self) -> tuple[np.ndarray, np.ndarray]:
        """(t_host_ns, data) of the buffered samples, oldest first."""
        with self._lock:
            if self._data is None or self._n == 0:
                return np.zeros(0, dtype=np.int64), np.zeros((0,))
            n = min(self._n, self.capacity)
            start = (self._n - n) % self.capacity
            order = (np.arange(n) + start) % self.capacity
            return self._t[order].copy(), self._data[order].copy()


class _StreamWorker:
    """Reads one device in its own thread, stamps samples on the host clock, feeds the
    preview always and the recorder's queue while a recording is attached."""

    def __init__(self, name: str, device: Device, info: DeviceInfo, mapper: TimeMapper,
                 queue_s: float, lag_ns: int, truth: Callable[[Sample], int] | None, preview_s: float):
        self.name, self.device, self.info, self.mapper = name, device, info, mapper
        rate = max(info.nominal_rate_hz, 1.0)
        self.queue = _SampleQueue(int(rate * queue_s) + 64)
        self.preview = _Preview(rate, preview_s)
        self.lag_ns = lag_ns  # temporal calibration: this stream's samples are stamped this much late
        self.truth = truth
        self.recording = False
        self.queue_drops = 0  # counted by the reader thread (queue full)
        self.backlog_drops = 0  # counted by the writer thread (compression backlog): one writer per counter
        self.stop = threading.Event()
        self.error = ""
        self._recent: collections.deque = collections.deque(maxlen=16384)  # receive times, for the live rate
        self.thread = threading.Thread(target=self._run, name=f"usdemo-read-{name}", daemon=True)

    def _run(self) -> None:
        while not self.stop.is_set():
            try:
                samples = self.device.read(0.05)
            except DeviceError as exc:
                self.error = str(exc)
                log.error("%s: %s", self.name, exc)
                self.stop.wait(0.5)  # the device is gone for good; keep the rest of the rig recording
                continue
            except Exception as exc:  # a driver bug must not take the other streams down
                self.error = f"{type(exc).__name__}: {exc}"
                log.exception("%s: reader failed", self.name)
                self.stop.wait(0.5)
                continue
            if not samples:
                continue
            self.error = ""
            stamped = self.mapper.map_samples(samples)
            batch = [_Stamped(s, int(t) - self.lag_ns) for s, t in zip(samples, stamped)]
            self._recent.extend(s.recv_ns for s in samples)
            if self.recording:
                self.queue_drops += self.queue.put(batch)
            self.preview.push(batch)

    def rate_hz(self, now_ns: int, window_s: float = 2.0) -> float:
        recent = list(self._recent)
        if len(recent) < 2:
            return 0.0
        cutoff = now_ns - int(window_s * 1e9)
        n = sum(1 for t in recent if t >= cutoff)
        span = min(window_s, (now_ns - recent[0]) * 1e-9)
        return n / span if span > 0 else 0.0

    def status(self, now_ns: int, written: int = 0) -> StreamStatus:
        st = self.device.stats.as_dict()
        clock = self.mapper.state()
        return StreamStatus(
            name=self.name, source=self.info.source, connected=bool(st.get("connected")), received=st["received"],
            written=written, dropped=st["dropped"], queue_drops=self.queue_drops + self.backlog_drops, gaps=st["gaps"],
            crc_errors=st["crc_errors"], reconnects=st["reconnects"], rate_hz=self.rate_hz(now_ns),
            nominal_rate_hz=self.info.nominal_rate_hz, clock_offset_ms=clock.offset_s * 1e3,
            clock_drift_ppm=clock.drift_ppm, clock_ok=clock.ok, last_error=self.error or st["last_error"],
        )  # fmt: skip


class Acquisition:
    """A rig's devices running: reader threads, clock mapping, live preview and status.

    The GUI keeps one running while the Acquire tab is open, so every stream is visible
    before, during and after a recording; :class:`Recorder` attaches to it to write a
    file. The CLI makes one per recording.
    """

    def __init__(self, devices: dict[str, Device], *, truth: dict[str, Callable[[Sample], int]] | None = None,
                 lag_ms: dict[str, float] | None = None, roi=None, queue_s: float = 4.0, preview_s: float = 10.0):
        from usdemo.acquire.video import RoiControl

        if not devices:
            raise DeviceError("no devices to record; configure a rig (see docs/rig.md) or use --simulate")
        self.devices = devices
        self.truth = truth or {}
        self.lag_ms = lag_ms or {}
        self.queue_s, self.preview_s = queue_s, preview_s
        self.roi = RoiControl(roi)  # the part of the video frame that is recorded
        self.workers: dict[str, _StreamWorker] = {}
        self.infos: dict[str, DeviceInfo] = {}
        self.failed: dict[str, str] = {}  # stream -> why it could not be opened (start(skip_failed=True))
        self.started_ns = 0

    @property
    def running(self) -> bool:
        return bool(self.workers)

    def start(self, *, skip_failed: bool = False) -> None:
        """Open and start every device, then read each in its own thread.

        By default any device that fails closes them all and raises. With
        ``skip_failed`` (the GUI) a device that raises DeviceError is left out, its
        message kept in ``failed``, and the others run; :meth:`reconnect` connects it later.
        """
        self.failed = {}
        try:
            for name, dev in self.devices.items():
                try:
                    self.infos[name] = dev.open()
                except DeviceError as exc:
                    if not skip_failed:
                        raise
                    self._give_up(name, exc)
            for name in list(self.infos):
                try:
                    self.devices[name].start()
                except DeviceError as exc:
                    if not skip_failed:
                        raise
                    self._give_up(name, exc)
        except BaseException:
            self._close_devices()
            raise
        if "video" in self.infos:
            self.roi.bind(tuple(self.infos["video"].shape[:2]))
        for name, info in self.infos.items():
            dev = self.devices[name]
            self.workers[name] = _StreamWorker(
                name, dev, info, mapper_for(info), self.queue_s, int(round(self.lag_ms.get(name, 0.0) * 1e6)),
                self.truth.get(name), self.preview_s,
            )  # fmt: skip
        for w in self.workers.values():
            w.thread.start()
        self.started_ns = time.monotonic_ns()

    def reconnect(self, name: str) -> DeviceInfo:
        """Close and reopen one device (the user's "reconnect" button), or connect one that
        failed at :meth:`start`. Not while recording. If it fails again the stream is left
        out (in ``failed``) and the DeviceError is raised."""
        w = self.workers.get(name)
        if w is not None and w.recording:
            raise DeviceError(f"{name}: stop the recording before reconnecting the device")
        if w is not None:
            w.stop.set()
            w.thread.join(2.0)
        dev = self.devices[name]
        for step in (dev.stop, dev.close):
            try:
                step()
            except Exception as exc:
                log.warning("%s: %s failed: %s", name, step.__name__, exc)
        try:
            info = dev.open()
            dev.start()
        except DeviceError as exc:
            self.workers.pop(name, None)
            self._give_up(name, exc)
            raise
        self.failed.pop(name, None)
        self.infos[name] = info
        if name == "video":
            self.roi.bind(tuple(info.shape[:2]))
        lag_ns = int(round(self.lag_ms.get(name, 0.0) * 1e6))
        nw = _StreamWorker(name, dev, info, mapper_for(info), self.queue_s, lag_ns, self.truth.get(name), self.preview_s)
        self.workers[name] = nw
        nw.thread.start()
        return info

    def set_roi(self, roi) -> bool:
        """Change the recorded region of the video frame: True now, False after the recording."""
        return self.roi.set(roi)

    def status(self, written: dict[str, int] | None = None) -> dict[str, StreamStatus]:
        now = time.monotonic_ns()
        written = written or {}
        # a snapshot: reconnect() may swap a worker from another thread meanwhile
        return {name: w.status(now, written.get(name, 0)) for name, w in list(self.workers.items())}

    def preview(self, name: str) -> tuple[np.ndarray, np.ndarray]:
        """The last ``preview_s`` seconds of a sample stream: (t_host_ns, data)."""
        return self.workers[name].preview.window()

    def latest(self, name: str) -> tuple[int, np.ndarray] | None:
        """The newest sample of a stream (for video: the newest full frame)."""
        w = self.workers.get(name)
        return None if w is None else w.preview.latest

    def stop(self) -> None:
        for w in self.workers.values():
            w.stop.set()
        for w in self.workers.values():
            if w.thread.is_alive() and w.thread is not threading.current_thread():
                w.thread.join(2.0)
        self._close_devices()
        self.workers = {}

    def _give_up(self, name: str, exc: Exception) -> None:
        self.failed[name] = str(exc)
        self.infos.pop(name, None)
        log.error("%s: %s", name, exc)
        try:
            self.devices[name].close()
        except Exception as close_exc:
            log.warning("closing %s failed: %s", name, close_exc)

    def _close_devices(self) -> None:
        for dev in self.devices.values():
            try:
                dev.stop()
            except Exception as exc:
                log.warning("stopping %s failed: %s", type(dev).__name__, exc)
            try:
                dev.close()
            except Exception as exc:
                log.warning("closing %s failed: %s", type(dev).__name__, exc)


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
        self._t0_ns = time.monotonic_ns()
        try:
            self._writer = RecordingWriter(
                self.path, subject=self.meta["subject"], operator=self.meta["operator"], notes=self.meta["notes"],
                frame_shape=frame_shape, streams=streams, sim=bool(acq.truth), compression=self.compression,
                swmr=True, flush_interval_s=self.flush_interval_s, t0_monotonic_ns=self._t0_ns,
                t0_utc_ns=time.time_ns(), extra_attrs=attrs, compress_threads=self.compress_threads,
            )  # fmt: skip
        except BaseException:
            acq.roi.release()
            if self._owns_acquisition:
                acq.stop()
            raise
        self._written = {name: 0 for name in acq.workers}
        # Counters in the file and the status count this recording only, not the preview before it.
        self._base = {name: w.device.stats.as_dict() for name, w in acq.workers.items()}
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

    def run(self, duration_s: float | None = None, status_interval_s: float = 0.5,
            stop_event: threading.Event | None = None) -> Iterator[RecorderStatus]:
        """Start, yield the status every ``status_interval_s`` until done, stop cleanly."""
        self.start()
        try:
            while self._state == "recording":
                if stop_event is not None and stop_event.is_set():
                    self.stop("stopped by user")
                if duration_s is not None and self.elapsed_s() >= duration_s:
                    self.stop("duration reached")
                if self._stop.wait(status_interval_s):
                    break
                yield self.status()
        finally:
            self.stop(self._stop_reason or "stopped")
            self.wait()
        yield self.status()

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
        stamped = [s for s in stamped if s.t_host_ns >= self._t0_ns]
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
