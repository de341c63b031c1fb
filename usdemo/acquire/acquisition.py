"""The acquisition: one reader thread per device, clock mapping, live preview and status.

Each device is read in its own thread and its samples stamped on the host clock; the
preview always gets them, and while a :class:`~usdemo.acquire.recorder.Recorder` is
attached a bounded queue per stream feeds its writer. The queue never blocks a device:
when the writer falls behind, further samples are dropped *and counted*
(``queue_drops``), never silently lost.
"""

from __future__ import annotations

import collections
import dataclasses
import logging
import threading
import time
from collections.abc import Callable

import numpy as np

from usdemo.acquire.clock import TimeMapper, mapper_for
from usdemo.acquire.device import Device, DeviceInfo, Sample
from usdemo.errors import DeviceError

log = logging.getLogger(__name__)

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
    clock_delay_ms: float = 0.0  # the residual delay after the clock mapping (median of recent samples)
    clock_ok: bool = False
    last_error: str = ""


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
        self.backlog_drops = 0  # counted by the recorder's writer thread (compression backlog): one writer per counter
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
            clock_drift_ppm=clock.drift_ppm, clock_delay_ms=clock.delay_p50_ms, clock_ok=clock.ok, last_error=self.error or st["last_error"],
        )  # fmt: skip


class Acquisition:
    """A rig's devices running: reader threads, clock mapping, live preview and status.

    The GUI keeps one running while the Acquire tab is open, so every stream is visible
    before, during and after a recording; :class:`Recorder` attaches to it to write a
    file. The CLI makes one per recording.
    """

    def __init__(self, devices: dict[str, Device], *, truth: dict[str, Callable[[Sample], int]] | None = None,
                 lag_ms: dict[str, float] | None = None, roi=None, queue_s: float = 4.0, preview_s: float = 10.0):
        from usdemo.acquire.roi import RoiControl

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
