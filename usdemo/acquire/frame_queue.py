"""What every frame source shares between its reader thread and ``read()``.

:class:`FrameGapDetector` counts frames lost from gaps between frame times (for sources
without a sequence number); :class:`SampleQueue` holds frames bounded in bytes and
counts what it has to discard. The capture card, the OpenIGTLink source and the
simulated card all use them, so their drop counters mean the same thing.
"""

from __future__ import annotations

import collections
import threading

from usdemo.acquire.device import DeviceStats, Sample


class FrameGapDetector:
    """Counts frames lost from gaps between successive frame times.

    A gap longer than 1.5 frame periods means ``round(gap / period) - 1`` frames were
    lost. The period is the nominal one unless the source clearly runs at another
    rate: the first ``warmup`` intervals are held back and judged together (so a card
    that reports 60 fps but delivers 30 is not charged with a false drop per frame),
    and afterwards the recent intervals are judged on every frame. The estimate is a
    low quantile of the intervals, not their median: losses only ever lengthen an
    interval, so the short ones are the true period even when a quarter of the frames
    go missing in a burst. A period more than 20 % off the nominal one is used instead
    and sets :attr:`rate_mismatch`. A perfectly regular loss of every other frame is
    indistinguishable from half the rate; the mismatch flag is what tells the user.
    """

    def __init__(self, nominal_fps: float | None, warmup: int = 8, window: int = 31):
        self.nominal_period_s = 1.0 / nominal_fps if nominal_fps and nominal_fps > 0 else None
        self.period_s = self.nominal_period_s
        self.rate_mismatch = False
        self._warmup = warmup
        self._held: list[float] | None = []
        self._window: collections.deque[float] = collections.deque(maxlen=window)
        self._last: float | None = None

    def reset(self) -> None:
        """Forget the previous frame (after an intended pause, not a fault)."""
        self._last = None

    def update(self, t_s: float) -> int:
        """Register a frame at time ``t_s`` (seconds); return frames lost just before it."""
        last, self._last = self._last, t_s
        if last is None:
            return 0
        dt = t_s - last
        if dt <= 0.0:
            return 0
        self._window.append(dt)
        if self._held is not None:
            self._held.append(dt)
            if len(self._held) < self._warmup:
                return 0
            held, self._held = self._held, None
            self._judge(held)
            return sum(self._lost(d) for d in held)
        if len(self._window) == self._window.maxlen:
            self._judge(self._window)
        return self._lost(dt)

    def _judge(self, intervals) -> None:
        estimate = sorted(intervals)[len(intervals) // 5]
        nominal = self.nominal_period_s
        if nominal is not None and abs(estimate / nominal - 1.0) <= 0.2:
            self.period_s, self.rate_mismatch = nominal, False
        else:
            self.period_s, self.rate_mismatch = estimate, nominal is not None

    def _lost(self, dt: float) -> int:
        if self.period_s is None or dt <= 1.5 * self.period_s:
            return 0
        return max(1, round(dt / self.period_s) - 1)


class SampleQueue:
    """Frames between the reader thread and ``read()``, bounded in bytes.

    When the consumer falls behind by more than ``max_bytes``, the oldest frames are
    discarded and counted as dropped, so memory stays bounded and the loss is visible.
    """

    def __init__(self, stats: DeviceStats, max_bytes: int):
        self._stats = stats
        self._max_bytes = max_bytes
        self._items: collections.deque[Sample] = collections.deque()
        self._bytes = 0
        self._cond = threading.Condition()
        self.discarded = 0

    def put(self, sample: Sample) -> None:
        with self._cond:
            self._items.append(sample)
            self._bytes += sample.data.nbytes
            evicted = 0
            while self._bytes > self._max_bytes and len(self._items) > 1:
                self._bytes -= self._items.popleft().data.nbytes
                evicted += 1
            self._cond.notify_all()
        if evicted:
            self.discarded += evicted
            self._stats.add(dropped=evicted, gaps=1)
            self._stats.last_error = (
                f"{self.discarded} frames discarded because nothing read them in time; read() more often"
            )

    def get_all(self, timeout: float) -> list[Sample]:
        with self._cond:
            if not self._items and timeout > 0:
                self._cond.wait(timeout)
            out = list(self._items)
            self._items.clear()
            self._bytes = 0
            return out

    def clear(self) -> None:
        with self._cond:
            self._items.clear()
            self._bytes = 0
