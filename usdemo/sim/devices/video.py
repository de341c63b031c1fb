"""The simulated ultrasound video source: the phantom, rendered along the scan, in real time.

:class:`SimVideoSource` stands in for a capture card behind :class:`~usdemo.acquire.
video.UvcCapture` (a V4L2 device cannot be faked from user space, so the twin is a
Device itself and shares the driver's ROI and buffering code). Frame
``k`` is acquired at the true time ``T_k = scan.t0_ns + k / fps`` and shows the probe
state at ``T_k``; its timestamps are what a V4L2 driver would give, shifted by the
injected video latency:

- ``device_t`` = the buffer timestamp in ms on the host monotonic clock, at
  ``T_k + latency + jitter`` (the Faults clock offset/drift apply, zero by default,
  because V4L2 already stamps on the host clock);
- ``recv_ns`` = when the frame is handed out, ``T_k + latency + jitter + transport delay``.

:func:`write_video_file` renders the same frames into a replay file, the test of the
real driver's path without hardware; :func:`run_twin` is the standalone entry point.
"""

from __future__ import annotations

import threading
import time
from typing import Callable, Sequence

import cv2
import numpy as np

from usdemo.acquire.device import Device, DeviceInfo, Sample
from usdemo.acquire.frame_queue import SampleQueue
from usdemo.acquire.roi import RoiControl, RoiMixin
from usdemo.acquire.threads import DeviceThreads
from usdemo.errors import ConfigError
from usdemo.jobs import Job, Progress, run_to_end, should_stop
from usdemo.sim.devices.faults import Faults
from usdemo.sim.devices.scan import SimulatedScan


BUFFERS = 4  # OpenCV's V4L2 backend queues four buffers: lateness up to that loses nothing


class FrameRenderer:
    """Renders the phantom at a probe state: at ``render_size``, then resized to ``size``.

    Rendering at a smaller internal size and upscaling is how a 640x480 @ 60 fps stream
    stays affordable on a small machine; B-mode frames are smooth enough that the
    upscale costs little realism. With ``render_size=None`` :meth:`fit` picks the size,
    and :meth:`render` keeps watching: the phantom's cost depends on where the probe is
    and the machine is shared, so a size that fitted at the start may stop fitting.
    When the running mean render time exceeds the budget, the internal size halves
    (down to a quarter of the output); ``downshifts`` counts these.
    """

    def __init__(self, phantom, size: tuple[int, int], render_size: tuple[int, int] | None = None):
        self.phantom = phantom
        self.size = (int(size[0]), int(size[1]))
        self.auto = render_size is None
        self.render_size = (int(render_size[0]), int(render_size[1])) if render_size else self.size
        self.budget_ms: float | None = None
        self.mean_ms = 0.0  # running mean render time at the current size
        self.downshifts = 0
        self._since_change = 0

    def render(self, state, frame_index: int, time_s: float | None = None) -> np.ndarray:
        """RGB uint8 (H, W, 3) for one state (arrays with a leading axis of length 1);
        ``time_s`` (scan time) drives the phantom's breathing."""
        start = time.perf_counter()
        rw, rh = self.render_size
        img = self.phantom.render(
            np.asarray(state.quat_wxyz)[0], np.asarray(state.wrench)[0], np.asarray(state.offset_mm)[0],
            size=(rh, rw), frame_index=int(frame_index), time_s=time_s,
        )
        if self.render_size != self.size:
            img = cv2.resize(img, self.size, interpolation=cv2.INTER_LINEAR)
        self._watch((time.perf_counter() - start) * 1e3)
        return img

    def _watch(self, ms: float) -> None:
        self._since_change += 1
        self.mean_ms = ms if self._since_change == 1 else 0.9 * self.mean_ms + 0.1 * ms
        if (self.auto and self.budget_ms is not None and self._since_change >= 20
                and self.mean_ms > self.budget_ms and self._halve()):
            self.downshifts += 1

    def _halve(self) -> bool:
        w, h = self.render_size
        smaller = (max(16, w // 2), max(16, h // 2))
        if smaller[0] < self.size[0] // 4 or smaller == self.render_size:
            return False
        self.render_size, self._since_change = smaller, 0
        return True

    def cost_ms(self, states) -> float:
        """Median time of one render over ``states`` (after one render to warm caches)."""
        self.render(states[0], 0, 0.0)
        times = []
        for i, state in enumerate(states):
            t = time.perf_counter()
            self.render(state, i + 1, 0.0)
            times.append(time.perf_counter() - t)
        return float(np.median(times) * 1e3)

    def fit(self, states, budget_ms: float) -> float:
        """The largest internal size (full, 1/2, 1/4 of the output) whose median render
        over ``states`` (probe states spread over the scan) fits ``budget_ms``; returns
        the cost at the size kept. With an explicit ``render_size`` it only measures."""
        if self.auto:
            self.render_size = self.size
        cost = self.cost_ms(states)
        while self.auto and cost > budget_ms and self._halve():
            cost = self.cost_ms(states)
        self.budget_ms, self._since_change = budget_ms, 0
        return cost


def sample_states(scan: SimulatedScan, n: int = 6) -> list:
    """Probe states spread over the scan, one per element (for timing the renderer)."""
    times = scan.demonstration.duration_s * (np.arange(n) + 0.5) / n
    return [scan.demonstration.state_at(np.array([t])) for t in times]


class SimVideoSource(RoiMixin, Device):
    """A simulated capture card: a Device that renders the phantom along ``scan``.

    ``size`` is (width, height); ``latency_ms`` is the constant video latency (the
    frame shows the probe at T but is stamped T + latency: what temporal calibration
    must find). Faults used: ``loss_rate`` (frames dropped), ``disconnect_at_s`` /
    ``reconnect_after_s`` (unplug, in seconds since ``scan.t0_ns``), ``delay_min_ms`` /
    ``delay_max_ms`` (transport delay), ``clock_offset_s`` / ``drift_ppm``.
    A frame is skipped when its render would finish more than ``BUFFERS`` periods
    late, as a V4L2 card overwrites its buffers when nobody fetches them; ``overruns``
    counts these. Drops are counted from the card's frame sequence (as V4L2's
    ``v4l2_buffer.sequence`` numbers frames): lost, overrun and unplugged frames alike,
    exactly, however many go missing. The capture-card driver, which OpenCV gives no
    sequence, estimates them from frame times instead (FrameGapDetector).
    """

    stream = "video"

    def __init__(
        self,
        scan: SimulatedScan,
        phantom,
        size: tuple[int, int] = (640, 480),
        fps: float = 60.0,
        faults: Faults | None = None,
        latency_ms: float = 0.0,
        *,
        render_size: tuple[int, int] | None = None,  # None: chosen at open() to fit half a frame period
        stamp_jitter_ms: float = 0.1,
        roi: Sequence[int] | None = None,
        max_buffer_mb: float = 256.0,
    ):
        super().__init__()
        if fps <= 0:
            raise ConfigError(f"simulated video rate {fps} fps must be positive")
        if not 0.0 <= stamp_jitter_ms < 0.25e3 / fps:
            raise ConfigError(f"stamp jitter {stamp_jitter_ms} ms must lie in [0, a quarter frame period)")
        self.scan, self.fps = scan, float(fps)
        self.faults = faults or Faults()
        self.latency_ns = round(latency_ms * 1e6)
        self.renderer = FrameRenderer(phantom, size, render_size)
        self._jitter_ms = stamp_jitter_ms
        self._roi_ctl = RoiControl(roi)
        self._info: DeviceInfo | None = None
        self._queue = SampleQueue(self.stats, int(max_buffer_mb * 2**20))
        self._threads = DeviceThreads()
        self._halt = self._threads.halt
        self._rng = self.faults.rng(salt=0x71DE0)
        self._seq = 0
        self._next_k: int | None = None
        self._last_k: int | None = None  # the last frame delivered; None after a pause
        self.overruns = 0
        self.render_ms: float | None = None

    # -- the clock model the driver never sees --------------------------------------
    def frame_time_ns(self, k: int | np.ndarray) -> int | np.ndarray:
        """True acquisition time of frame ``k`` (host monotonic ns)."""
        return self.scan.t0_ns + np.round(np.asarray(k, dtype=np.float64) * 1e9 / self.fps).astype(np.int64)

    def _device_ms(self, stamp_ns: int) -> float:
        return self.scan.t0_ns * 1e-6 + 1e3 * float(self.faults.device_time_s((stamp_ns - self.scan.t0_ns) * 1e-9))

    def true_ns(self, sample: Sample) -> int:
        """The true acquisition time of a frame this source produced, from its device_t."""
        stamp_s = float(self.faults.true_time_s((float(sample.device_t) - self.scan.t0_ns * 1e-6) * 1e-3))
        k = round((stamp_s - self.latency_ns * 1e-9) * self.fps)
        return int(self.frame_time_ns(k))

    # -- Device -----------------------------------------------------------------------
    def open(self) -> DeviceInfo:
        if self._info is not None:
            return self._info
        w, h = self.renderer.size
        self._roi_ctl.bind((h, w))
        # Half a period for rendering leaves the other half of a core to the recorder.
        self.render_ms = self.renderer.fit(sample_states(self.scan), 0.5e3 / self.fps)
        warnings = []
        if self.render_ms > 0.8e3 / self.fps:
            warnings.append(
                f"rendering takes {self.render_ms:.1f} ms per frame, too slow for {self.fps:g} fps; "
                "pass a smaller render_size or a lower fps"
            )
        self._info = DeviceInfo(
            stream="video",
            source="sim:video",
            nominal_rate_hz=self.fps,
            units="RGB uint8",
            shape=self._roi_ctl.shape(),
            device_clock="ms_monotonic",
            device_clock_hz=1000.0,
            warnings=warnings,
            extra={"frame_size": [w, h], "render_size": list(self.renderer.render_size),
                   "render_size_adapts": self.renderer.auto,
                   "latency_ms": self.latency_ns * 1e-6, "render_ms": self.render_ms},
        )
        self.stats.connected = True
        return self._info

    def start(self) -> None:
        self.open()
        if self._threads.running:
            return
        self._threads.stop()  # a renderer that ended on its own
        self._queue.clear()
        self._last_k = None  # a pause by stop() is not a drop
        # Begin a few frames ahead so the first one can be rendered before it is due.
        now_k = (time.monotonic_ns() - self.scan.t0_ns) * self.fps * 1e-9
        self._next_k = max(int(np.ceil(now_k)) + 2, self._next_k or 0)
        self._threads.start(("sim video", self._run))

    def read(self, timeout: float = 0.1) -> list[Sample]:
        return self._queue.get_all(timeout)

    def stop(self) -> None:
        self._threads.stop()

    def close(self) -> None:
        self.stop()
        self._info = None
        self.stats.connected = False

    @property
    def info(self) -> DeviceInfo | None:
        return self._info

    # -- the card ---------------------------------------------------------------------
    def _unplugged(self, t_ns: int) -> bool:
        return self.faults.unplugged_at(t_ns, self.scan.t0_ns)

    def _run(self) -> None:
        period_ns = 1e9 / self.fps
        while not self._halt.is_set():
            k = self._next_k
            self._next_k = k + 1
            t_ns = int(self.frame_time_ns(k))
            # Every frame draws its random numbers, used or not, so a seed gives one run.
            lost = self._rng.random() < self.faults.loss_rate
            stamp_ns = t_ns + self.latency_ns + round(self._rng.uniform(0.0, self._jitter_ms) * 1e6)
            due_ns = stamp_ns + round(float(self.faults.delay_s(self._rng)) * 1e9)
            if self._unplugged(t_ns):
                if self.stats.connected:
                    self.stats.connected = False
                    self.stats.last_error = "simulated card unplugged"
                self._halt.wait(max(0.0, (due_ns - time.monotonic_ns()) * 1e-9))
                continue
            if not self.stats.connected:
                self.stats.add(reconnects=1)
                self.stats.connected = True
                self.stats.last_error = ""
            if lost:
                continue
            if time.monotonic_ns() > due_ns + BUFFERS * period_ns:
                self.overruns += 1
                continue
            frame = self.renderer.render(self.scan.state_at_host(np.array([t_ns])), k,
                                         float(self.scan.scan_time_s(t_ns)))
            wait_s = (due_ns - time.monotonic_ns()) * 1e-9
            if wait_s > 0 and self._halt.wait(wait_s):
                self._next_k = k  # not delivered: it is due again after a restart
                return
            self._deliver(frame, time.monotonic_ns(), self._device_ms(stamp_ns), k)

    def _deliver(self, frame: np.ndarray, recv_ns: int, device_ms: float, k: int) -> None:
        data = np.ascontiguousarray(self._roi_ctl.apply(frame))  # a crop is copied, a full frame is not
        lost = 0 if self._last_k is None else max(0, k - self._last_k - 1)
        self._last_k = k
        self.stats.add(received=1, dropped=lost, gaps=1 if lost else 0)
        self._queue.put(Sample(data=data, recv_ns=recv_ns, device_t=device_ms, seq=self._seq))
        self._seq += 1


def _demonstration(scan_or_demo):
    return scan_or_demo.demonstration if isinstance(scan_or_demo, SimulatedScan) else scan_or_demo


def video_file_job(
    path: str,
    demonstration,
    phantom,
    size: tuple[int, int] = (640, 480),
    fps: float = 60.0,
    duration_s: float | None = None,
    fourcc: str = "MJPG",
    *,
    render_size: tuple[int, int] | None = None,
    stop=None,
) -> Job[int]:
    """Render the demonstration into a video file that :class:`UvcCapture` can replay (a job).

    Frame ``k`` shows the probe at demonstration time ``k / fps``; replayed, its
    ``device_t`` (presentation time, ms) is ``1000 k / fps``, so the true state of a
    replayed frame is ``demonstration.state_at(device_t / 1000)``. ``demonstration``
    may be a :class:`SimulatedScan`. MJPG in .avi is quick and what a card gives;
    FFV1 (.avi/.mkv) is lossless. Yields Progress per frame; returns the number of
    frames written (fewer when stopped).
    """
    demo = _demonstration(demonstration)
    duration = demo.duration_s if duration_s is None else float(duration_s)
    if duration <= 0 or fps <= 0:
        raise ConfigError(f"a replay file needs a positive duration and rate (got {duration} s, {fps} fps)")
    if len(fourcc) != 4:
        raise ConfigError(f"FOURCC {fourcc!r} must be four characters, e.g. MJPG or FFV1")
    renderer = FrameRenderer(phantom, size, render_size or size)  # offline: no time budget
    writer = cv2.VideoWriter(str(path), cv2.CAP_FFMPEG, cv2.VideoWriter_fourcc(*fourcc), float(fps), renderer.size)
    if not writer.isOpened():
        raise ConfigError(f"cannot write {path} with codec {fourcc}; use .avi with MJPG or FFV1, or .mp4 with mp4v")
    total = int(np.floor(duration * fps + 1e-9))
    written = 0
    try:
        for k in range(total):
            if should_stop(stop):
                break
            state = demo.state_at(np.array([k / fps]))
            writer.write(cv2.cvtColor(renderer.render(state, k, k / fps), cv2.COLOR_RGB2BGR))
            written += 1
            yield Progress("step", step=written, steps=total)
    finally:
        writer.release()
    kind = "stopped" if written < total else "done"
    message = f"simulated video: wrote {written} frames to {path}; replay it with UvcCapture({str(path)!r})"
    yield Progress(kind, step=written, steps=total, message=message, result=written)
    return written


def write_video_file(path: str, demonstration, phantom, size: tuple[int, int] = (640, 480), fps: float = 60.0,
                     duration_s: float | None = None, fourcc: str = "MJPG", **options) -> int:
    """:func:`video_file_job` driven to its end; returns the number of frames written."""
    return run_to_end(video_file_job(path, demonstration, phantom, size, fps, duration_s, fourcc, **options))


def run_twin(
    path: str,
    demonstration,
    phantom,
    size: tuple[int, int] = (640, 480),
    fps: float = 60.0,
    duration_s: float | None = None,
    fourcc: str = "MJPG",
    stop: threading.Event | None = None,
    render_size: tuple[int, int] | None = None,
    print_fn: Callable[[str], None] = print,
) -> int:
    """Standalone video twin: a capture card cannot be emulated from user space, so the
    twin writes the replay file that ``UvcCapture(path)`` then plays like a live card.
    Stops early when ``stop`` is set; returns the number of frames written."""
    w, h = size
    print_fn(f"simulated video: rendering {w}x{h} @ {fps:g} fps into {path}")
    job = video_file_job(path, demonstration, phantom, size, fps, duration_s, fourcc, render_size=render_size, stop=stop)
    final = []
    n = run_to_end(job, lambda event: event.final and final.append(event))
    print_fn(final[-1].message)
    return n
