"""The time mappers' shared interface and the simple ones (no clock fit).

:class:`TimeMapper` is what every mapper offers: ``update`` for one sample,
``map_batch`` for arrays (the same numbers, vectorized), ``map_samples`` for driver
output and ``state`` (a :class:`ClockState`) for the live status line.
:class:`NaiveClock` stamps the receive time, :class:`HostClock` trusts a device time
that is already on the host clock, and :class:`Unwrapper` undoes counter wrap-around.
The fitted mapper for a device with a clock of its own is
:class:`usdemo.acquire.clock.ClockMapper`.
"""

from __future__ import annotations

import abc
import dataclasses
import math
import threading
from typing import Sequence

import numpy as np

from usdemo.acquire.device import Sample
from usdemo.errors import ConfigError

_SCALAR_BELOW = 24  # batches this small go through the per-sample path
_RING = 4096  # recent transport delays kept for the status line
_NEVER = -(2**62)  # "no output yet": below any host time
_INT64_MIN = np.iinfo(np.int64).min


@dataclasses.dataclass(frozen=True)
class ClockState:
    """What a mapper reports for the live status line and the GUI's clock display."""

    kind: str  # "fit" (device clock mapped), "host" (device clock is the host's), "naive"
    phase: str  # "empty", "warmup" (offset only, drift not yet observable), "tracking"
    ok: bool  # the mapping can be trusted now
    offset_s: float  # host time minus device time at the newest sample
    drift_ppm: float  # the device clock runs fast (+) or slow (-) against the host by this much
    delay_p50_ms: float  # estimated transport delay (receive - corrected) of recent samples
    delay_p99_ms: float
    delay_max_ms: float
    samples: int  # samples mapped from their device time
    reordered: int  # samples that arrived after a sample with a later device time
    fallbacks: int  # samples stamped with their receive time (no or implausible device time)
    resets: int  # times the device clock jumped and the fit started over
    span_s: float  # device time covered by the fit window
    message: str


def _check_hz(hz: float) -> float:
    try:
        hz = float(hz)
    except (TypeError, ValueError):
        raise ConfigError(f"device clock rate {hz!r} is not a number: give ticks per second, e.g. 1e6") from None
    if not math.isfinite(hz) or hz <= 0:
        raise ConfigError(f"device clock rate {hz} Hz is invalid: give ticks per second > 0, e.g. 1e6")
    return hz


class TimeMapper(abc.ABC):
    """Maps (raw device time, host receive time) to a corrected host time in ns."""

    kind = "naive"

    def __init__(self) -> None:
        # update() runs on the acquisition thread, state() on the GUI's: one lock.
        self._lock = threading.Lock()
        self._ring = np.zeros(_RING, dtype=np.int64)
        self._ring_n = 0
        self.samples = 0
        self.reordered = 0
        self.fallbacks = 0
        self.resets = 0

    @abc.abstractmethod
    def update(self, device_t: int | float | None, recv_ns: int) -> int:
        """The corrected host time (ns) of one sample."""

    @abc.abstractmethod
    def map_batch(self, device_t, recv_ns) -> np.ndarray:
        """Corrected host times (int64 ns) of samples in arrival order; NaN device_t = none."""

    @abc.abstractmethod
    def state(self) -> ClockState:
        """A snapshot for the status line."""

    def map_samples(self, samples: Sequence[Sample]) -> np.ndarray:
        """Corrected host times (int64 ns) of a driver's samples, in the order given."""
        recv = np.array([s.recv_ns for s in samples], dtype=np.int64)
        values = [s.device_t for s in samples]
        ints = [v for v in values if v is not None]
        if ints and all(isinstance(v, (int, np.integer)) for v in ints):
            # Integer clocks stay integers: nanoseconds since 1970 need 61 bits, a float has 53.
            has = np.array([v is not None for v in values])
            out = recv.copy()
            out[has] = self.map_batch(np.array(ints, dtype=np.int64), recv[has])
            with self._lock:
                self.fallbacks += int(has.size - has.sum())
            return out
        return self.map_batch(np.array([np.nan if v is None else v for v in values], dtype=np.float64), recv)

    @staticmethod
    def _arrays(device_t, recv_ns) -> tuple[np.ndarray, np.ndarray]:
        device = np.asarray(device_t)
        if device.dtype == object:
            device = np.array([np.nan if v is None else v for v in device.ravel()], dtype=np.float64)
        recv = np.asarray(recv_ns, dtype=np.int64)
        if device.ndim != 1 or device.shape != recv.shape:
            raise ValueError(f"device_t {device.shape} and recv_ns {recv.shape} must be 1-D arrays of one length")
        return device, recv

    def _record(self, delay_ns: np.ndarray) -> None:
        n = delay_ns.size
        if n >= _RING:
            self._ring[:] = delay_ns[-_RING:]
            self._ring_n = _RING
            return
        start = self._ring_n % _RING
        idx = (np.arange(n) + start) % _RING
        self._ring[idx] = delay_ns
        self._ring_n += n

    def _delays_ms(self) -> tuple[float, float, float]:
        n = min(self._ring_n, _RING)
        if n == 0:
            return 0.0, 0.0, 0.0
        d = self._ring[:n] * 1e-6
        p50, p99 = np.percentile(d, [50, 99])
        return float(p50), float(p99), float(d.max())


class NaiveClock(TimeMapper):
    """The baseline: a sample's time is when it was received."""

    kind = "naive"

    def update(self, device_t, recv_ns: int) -> int:
        with self._lock:
            self.fallbacks += 1
        return int(recv_ns)

    def map_batch(self, device_t, recv_ns) -> np.ndarray:
        _, recv = self._arrays(device_t, recv_ns)
        with self._lock:
            self.fallbacks += recv.size
        return recv.copy()

    def state(self) -> ClockState:
        with self._lock:
            return ClockState("naive", "tracking" if self.fallbacks else "empty", True, 0.0, 0.0, 0.0, 0.0, 0.0,
                              0, 0, self.fallbacks, 0, 0.0, "clock: receive time (device has no clock)")


class HostClock(TimeMapper):
    """A device whose clock already is the host monotonic clock (V4L2 buffer times).

    The device time is used as is where it is plausible: not zero (OpenCV reports 0
    before the first frame), not after the receive time, at most ``max_delay_s`` before
    it. Anything else falls back to the receive time and is counted.
    """

    kind = "host"

    def __init__(self, hz: float = 1000.0, max_delay_s: float = 1.0, ahead_tolerance_s: float = 0.002):
        super().__init__()
        self.hz = _check_hz(hz)
        self.max_delay_ns = int(max_delay_s * 1e9)
        self.ahead_ns = int(ahead_tolerance_s * 1e9)
        self._out_last = _NEVER
        self._d_last = -math.inf

    def update(self, device_t, recv_ns: int) -> int:
        nan = np.nan if device_t is None else device_t
        return int(self.map_batch(np.array([nan], dtype=np.float64), np.array([recv_ns], dtype=np.int64))[0])

    def map_batch(self, device_t, recv_ns) -> np.ndarray:
        device, recv = self._arrays(device_t, recv_ns)
        device = device.astype(np.float64)
        with np.errstate(invalid="ignore"):
            dev_ns = np.where(np.isfinite(device), np.rint(device * (1e9 / self.hz)), 0.0)
        ok = np.isfinite(device) & (device > 0) & (dev_ns <= recv + self.ahead_ns) & (dev_ns >= recv - self.max_delay_ns)
        out = recv.copy()
        with self._lock:
            self.fallbacks += int(np.count_nonzero(~ok))
            if not ok.any():
                return out
            d, r = device[ok], recv[ok]
            mapped = np.minimum(dev_ns[ok].astype(np.int64), r)
            # Frames in device order get non-decreasing times; late ones never pass them.
            prev_max = np.maximum.accumulate(np.concatenate(([self._d_last], d)))[:-1]
            in_order = d >= prev_max
            run = np.maximum(np.maximum.accumulate(np.where(in_order, mapped, _INT64_MIN)), self._out_last)
            mapped = np.where(in_order, run, np.minimum(mapped, run))
            self._out_last = int(run[-1])
            self._d_last = max(self._d_last, float(d.max()))
            self.samples += d.size
            self.reordered += int(np.count_nonzero(~in_order))
            self._record(r - mapped)
            out[ok] = mapped
        return out

    def state(self) -> ClockState:
        with self._lock:
            p50, p99, dmax = self._delays_ms()
            total = self.samples + self.fallbacks
            ok = total > 0 and self.fallbacks <= 0.01 * total
            if total == 0:
                msg = "clock: host clock, no samples yet"
            elif ok:
                msg = f"clock: host clock, delay p50 {p50:.1f} / p99 {p99:.1f} ms"
            else:
                msg = f"clock: {self.fallbacks} of {total} device times implausible, receive time used"
            return ClockState("host", "tracking" if self.samples else "empty", ok, 0.0, 0.0, p50, p99, dmax,
                              self.samples, self.reordered, self.fallbacks, 0, 0.0, msg)


class Unwrapper:
    """Turns a counter that wraps modulo ``wrap`` into an unbounded count.

    Each value is placed nearest to the previous one, so any number of wraps and small
    steps backwards (reordered packets) come out right as long as consecutive values
    are less than half a wrap apart (35 min for a u32 microsecond timer). With
    ``wrap=None`` values pass through (integers stay integers).
    """

    def __init__(self, wrap: int | None):
        if wrap is not None and (int(wrap) != wrap or wrap < 2):
            raise ConfigError(f"device clock wrap {wrap!r} is invalid: give the counter modulus, e.g. 2**32")
        self.wrap = None if wrap is None else int(wrap)
        self._last_raw: int | None = None
        self._last = 0

    def valid(self, raw: np.ndarray) -> np.ndarray:
        """Which raw values are readings of this counter (integral, in [0, wrap))."""
        with np.errstate(invalid="ignore"):
            ok = np.isfinite(raw) if raw.dtype.kind == "f" else np.ones(raw.shape, bool)
            if self.wrap is not None:
                ok &= (raw >= 0) & (raw < self.wrap)
                if raw.dtype.kind == "f":
                    ok &= raw == np.floor(raw)
        return ok

    def __call__(self, raw: int | float) -> int | float:
        if self.wrap is None:
            return int(raw) if isinstance(raw, (int, np.integer)) else float(raw)
        raw = int(raw)
        if self._last_raw is None:
            self._last = raw
        else:
            step = (raw - self._last_raw) % self.wrap
            self._last += step - self.wrap if step >= self.wrap // 2 else step
        self._last_raw = raw
        return self._last

    def batch(self, raw: np.ndarray) -> np.ndarray:
        """Unwrap valid raw values (see :meth:`valid`) in order: int64, or as given without wrap."""
        if self.wrap is None:
            return raw.astype(np.int64 if raw.dtype.kind in "iu" else np.float64)
        raw = raw.astype(np.int64)
        if raw.size == 0:
            return raw
        first = self._last_raw is None
        prev = np.concatenate(([raw[0] if first else self._last_raw], raw[:-1]))
        step = (raw - prev) % self.wrap
        step[step >= self.wrap // 2] -= self.wrap
        out = (raw[0] if first else self._last) + np.cumsum(step)
        self._last_raw, self._last = int(raw[-1]), int(out[-1])
        return out
