"""One clock: every sample gets a time on the host monotonic clock.

A sample's receive time is its acquisition time plus a transport delay (USB polling,
the serial driver, UDP buffering, the scheduler) that varies from sample to sample by
milliseconds. A device with a clock of its own stamps acquisition exactly, but on its
own axis: offset from the host clock and running at a slightly different rate
(crystal drift, tens of ppm). Transport only ever *adds* delay, so the points
``(device time, receive time - device time)`` lie on or above one line, and the
lowest of them show where it is. :class:`ClockMapper` estimates that lower envelope
online and maps each device time through it:

    host = R0 + x + a + s * x,   x = device seconds since the anchor sample

with ``a + s * x`` the envelope of ``y = receive - device``. The slope comes from the
lower convex hull of the points in a sliding window, as in Moon, Skelly & Towsley's
linear-programming estimator of clock skew (1999); the line is then lowered until it
supports every point. docs/clock.md has the method, the measured figures and the
caveat: a *constant* latency (the smallest transport delay, a sensor's filter delay)
is invisible to any clock fit and is removed by temporal calibration instead.

Mappers share one interface (:class:`TimeMapper`): ``update`` for one sample,
``map_batch`` for arrays (the same numbers, vectorized), ``map_samples`` for driver
output and ``state`` for the live status line. :func:`mapper_for` picks one from a
device's :class:`~usdemo.acquire.device.DeviceInfo`.
"""

from __future__ import annotations

import collections
import math

import numpy as np

from usdemo.acquire.device import DeviceInfo
from usdemo.errors import ConfigError

from usdemo.acquire.timemap import (_INT64_MIN, _NEVER, _RING, _SCALAR_BELOW, ClockState, HostClock, NaiveClock, TimeMapper,
                                   Unwrapper, _check_hz)

__all__ = ["ClockMapper", "ClockState", "HostClock", "NaiveClock", "TimeMapper", "Unwrapper", "mapper_for"]


class ClockMapper(TimeMapper):
    """Maps a device's own clock onto the host clock along the lower delay envelope.

    ``hz`` is device ticks per second, ``wrap`` the counter's modulus (2**32 for a u32
    timer or sequence number) or None. ``window_s`` is how much device time the fit
    looks back over: older points are forgotten so the fit follows a drift that changes
    (a crystal warming up). The envelope is refitted every ``refit_s`` of device time
    from the lowest point of each ``refit_s`` block; between refits a sample costs a
    handful of arithmetic operations.

    Until the window spans ``warmup_s`` and holds ``warmup_n`` samples the drift is not
    observable above the delay noise, so the slope is shrunk towards 0 (offset only: a
    running minimum) and grows to the fitted slope: no step when the fit takes over.

    The slope is that of the lower hull's edge at the window's middle (Moon et al.)
    unless an edge nearer the present, down to ``track_s`` and ``track_n`` samples back,
    lies more than ``agree_s`` higher at the newest sample: then the drift has changed
    and the recent edge is used (see :meth:`_fit_slope`). A corrected time is never
    later than its receive time, and samples arriving in device-time order get
    non-decreasing times (a late one never passes a sample already stamped).

    A step of the device clock against the host clock larger than ``max_jump_s`` is a
    reset (reboot, restarted stream), never delay: the fit starts over. Beyond
    ``max_drift_ppm`` the device's stated rate is wrong and ``state().ok`` is False.
    ``zero_means_unset``: a device time of exactly 0 means "no time" (OpenIGTLink).
    """

    kind = "fit"

    def __init__(self, hz: float, wrap: int | None = None, window_s: float = 30.0, *, refit_s: float = 0.05,
                 warmup_s: float = 2.0, warmup_n: int = 300, track_s: float = 3.0, track_n: int = 600,
                 agree_s: float = 2e-4, max_jump_s: float = 1.0, max_drift_ppm: float = 1000.0,
                 zero_means_unset: bool = False):
        super().__init__()
        self.hz = _check_hz(hz)
        self._unwrap = Unwrapper(wrap)
        options = dict(window_s=window_s, refit_s=refit_s, track_s=track_s, agree_s=agree_s, max_jump_s=max_jump_s,
                       max_drift_ppm=max_drift_ppm, warmup_s=warmup_s, warmup_n=warmup_n, track_n=track_n)
        for name, value in options.items():
            positive = name not in ("warmup_s", "warmup_n", "track_n")
            if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value) \
                    or value < 0 or (positive and value == 0):
                raise ConfigError(f"clock option {name}={value!r} is invalid: give a "
                                  f"{'positive' if positive else 'non-negative'} number")
        self.window_s, self.refit_s = float(window_s), float(refit_s)
        self.warmup_s, self.warmup_n = float(warmup_s), int(warmup_n)
        self.track_s, self.track_n, self.agree_s = float(track_s), int(track_n), float(agree_s)
        self.max_jump_s, self.max_drift_ppm = float(max_jump_s), float(max_drift_ppm)
        self.zero_means_unset = bool(zero_means_unset)
        self._jump_ticks = self.max_jump_s * self.hz
        self._jump_ns = int(self.max_jump_s * 1e9)
        # The lowest point of each closed block in the window, and its sample count.
        self._bx: collections.deque[float] = collections.deque()
        self._by: collections.deque[float] = collections.deque()
        self._bn: collections.deque[int] = collections.deque()
        self._has_epoch = False
        self._out_last = _NEVER  # output of the in-order sample with the latest device time
        self._d_last: int | float = 0
        self._reset_note = ""

    # -- the epoch: one stretch of device time without jumps, anchored at its first sample
    def _start_epoch(self, d: int | float, recv: int, reason: str = "") -> None:
        if self._has_epoch:
            self.resets += 1
            self._reset_note = reason + self._rate_hint(recv)
        self._has_epoch = True
        self._R0, self._D0 = recv, d
        self._a, self._s, self._s_fit, self._span, self._weight = 0.0, 0.0, 0.0, 0.0, 0.0
        self._bx.clear()
        self._by.clear()
        self._bn.clear()
        self._win_n = 0
        self._blk_k, self._blk_x, self._blk_y, self._blk_n = math.inf, 0.0, 0.0, 0
        self._next_refit = self.refit_s
        self._dmax = d
        self._above_since: int | None = None
        self._n0 = self.samples

    def _rate_hint(self, recv: int) -> str:
        host_s = (recv - self._R0) * 1e-9
        dev_s = (self._dmax - self._D0) / self.hz
        if host_s < 0.2 or dev_s <= 0:
            return ""
        ratio = dev_s / host_s
        if abs(ratio - 1.0) < 0.01:
            return ""
        return f"; it ran at {ratio:.3g}x the host clock: is its rate ({self.hz:g} Hz) right?"

    def _valid(self, device_t) -> bool:
        if device_t is None or isinstance(device_t, bool):
            return False
        try:
            v = float(device_t)
        except (TypeError, ValueError):
            return False
        if not math.isfinite(v) or (self.zero_means_unset and v == 0.0):
            return False
        wrap = self._unwrap.wrap
        return wrap is None or (0 <= v < wrap and v == math.floor(v))

    def update(self, device_t: int | float | None, recv_ns: int) -> int:
        recv = int(recv_ns)
        with self._lock:
            if not self._valid(device_t):
                self.fallbacks += 1
                return recv
            return self._one(self._unwrap(device_t), recv)

    def _one(self, d: int | float, recv: int) -> int:
        """The reference path for one unwrapped sample; map_batch's fast path must agree."""
        if not self._has_epoch:
            self._start_epoch(d, recv)
        elif d < self._dmax - self._jump_ticks:
            self._start_epoch(d, recv, f"device clock stepped back {(self._dmax - d) / self.hz:.3g} s")
        x = (d - self._D0) / self.hz
        y = (recv - self._R0) * 1e-9 - x
        k = y - self._s * x
        if self._a - k > self.max_jump_s:
            self._start_epoch(d, recv, f"device clock jumped {self._a - k:.3g} s ahead of the host clock")
            x = y = k = 0.0
        elif k - self._a > self.max_jump_s:
            # A delay spike ends; a stalled or slowed device clock does not.
            if self._above_since is None:
                self._above_since = recv
            elif recv - self._above_since > self._jump_ns:
                self._start_epoch(d, recv, "device clock stalled against the host clock")
                x = y = k = 0.0
        else:
            self._above_since = None
        if k < self._a:
            self._a = k
        if k < self._blk_k:
            self._blk_k, self._blk_x, self._blk_y = k, x, y
        self._blk_n += 1
        in_order = d >= self._dmax
        if in_order:
            self._dmax = d
            if x >= self._next_refit:
                self._refit(x)
        out = min(self._R0 + round((x + self._a + self._s * x) * 1e9), recv)
        if in_order:
            out = max(out, self._out_last)
            self._out_last, self._d_last = out, d
        else:
            self.reordered += 1
            out = min(out, self._out_last)
        self.samples += 1
        self._ring[self._ring_n % _RING] = recv - out
        self._ring_n += 1
        return out

    def map_batch(self, device_t, recv_ns) -> np.ndarray:
        device, recv = self._arrays(device_t, recv_ns)
        with self._lock:
            ok = self._unwrap.valid(device)
            if self.zero_means_unset:
                ok &= device != 0
            out = recv.copy()
            self.fallbacks += int(np.count_nonzero(~ok))
            idx = np.flatnonzero(ok)
            d_all, r_all = self._unwrap.batch(device[idx]), recv[idx]
            res = np.empty(idx.size, dtype=np.int64)
            i, n, chunk = 0, idx.size, 64
            if n <= _SCALAR_BELOW:  # numpy's per-call cost exceeds the work
                for i, (d, r) in enumerate(zip(d_all.tolist(), r_all.tolist())):
                    res[i] = self._one(d, r)
                i = n
            while i < n:
                done = self._fast(d_all[i:i + chunk], r_all[i:i + chunk], res[i:i + chunk]) if self._has_epoch else 0
                i += done
                if done < min(chunk, n - i + done):
                    # The next sample refits or breaks the rules: the reference path takes it.
                    res[i] = self._one(d_all[i].item(), int(r_all[i]))
                    i += 1
                    chunk = max(64, 2 * done)
                else:
                    chunk *= 2
            out[idx] = res
        return out

    def _fast(self, d: np.ndarray, recv: np.ndarray, out: np.ndarray) -> int:
        """Map the leading samples that need no refit and no reset; return how many."""
        x = (d - self._D0) / self.hz
        y = (recv - self._R0) * 1e-9 - x
        k = y - self._s * x
        kmin = np.minimum.accumulate(k)
        a_prev = np.minimum(self._a, np.concatenate(([math.inf], kmin[:-1])))
        dmax_prev = np.maximum.accumulate(np.concatenate(([self._dmax], d[:-1])))
        in_order = d >= dmax_prev
        special = ((d < dmax_prev - self._jump_ticks) | (np.abs(a_prev - k) > self.max_jump_s)
                   | (in_order & (x >= self._next_refit)))
        hits = np.flatnonzero(special)
        m = int(hits[0]) if hits.size else d.size
        if m == 0:
            return 0
        x, k, recv, in_order = x[:m], k[:m], recv[:m], in_order[:m]
        a_run = np.minimum(self._a, kmin[:m])
        mapped = np.minimum(self._R0 + np.rint((x + a_run + self._s * x) * 1e9).astype(np.int64), recv)
        run = np.maximum(np.maximum.accumulate(np.where(in_order, mapped, _INT64_MIN)), self._out_last)
        mapped = np.where(in_order, run, np.minimum(mapped, run))
        best = int(np.argmin(k))
        if k[best] < self._blk_k:
            self._blk_k, self._blk_x, self._blk_y = float(k[best]), float(x[best]), float(y[best])
        self._blk_n += m
        self._a = float(a_run[-1])
        self._dmax = max(self._dmax, d[:m].max().item())
        self._out_last = int(run[-1])
        last_in_order = np.flatnonzero(in_order)
        if last_in_order.size:
            self._d_last = d[last_in_order[-1]].item()
        self._above_since = None
        self.samples += m
        self.reordered += int(m - last_in_order.size)
        self._record(recv - mapped)
        out[:m] = mapped
        return m

    # -- the fit
    def _refit(self, x_now: float) -> None:
        if self._blk_n:
            self._bx.append(self._blk_x)
            self._by.append(self._blk_y)
            self._bn.append(self._blk_n)
            self._win_n += self._blk_n
            self._blk_k, self._blk_n = math.inf, 0
        cutoff = x_now - self.window_s
        while self._bx and self._bx[0] < cutoff:
            self._bx.popleft()
            self._by.popleft()
            self._win_n -= self._bn.popleft()
        xs = np.fromiter(self._bx, np.float64, len(self._bx))
        ys = np.fromiter(self._by, np.float64, len(self._by))
        lo = float(xs.min())
        span = float(xs.max()) - lo
        s_fit = self._fit_slope(xs, ys, x_now, lo, span)
        weight = min(1.0, span / self.warmup_s if self.warmup_s > 0 else 1.0,
                     (self.samples - self._n0) / self.warmup_n if self.warmup_n > 0 else 1.0)
        s = weight * s_fit
        self._s, self._s_fit, self._span, self._weight = s, s_fit, span, weight
        # Lowered onto the points: the line supports them all (the LP constraint).
        self._a = float(np.min(ys - s * xs))
        self._next_refit = x_now + self.refit_s

    def _fit_slope(self, xs: np.ndarray, ys: np.ndarray, x_now: float, lo: float, span: float) -> float:
        """The slope to map with: the longest look-back whose line agrees with the shorter ones.

        Moon et al.'s edge at the window's middle is the most precise for a constant
        drift but lags a drift change by half a window. Edges nearer the present follow
        a change sooner but rest on fewer points. Every hull edge supports all points and
        the hull is convex, so at the newest point a more recent edge is never lower: a
        clear excess (more than ``agree_s``) means the drift changed since, and the more
        recent edge is taken (Lepski's rule of choosing the widest window that agrees
        with every narrower one).
        """
        # Sparse streams need a longer look-back for the same number of envelope points.
        shortest = max(self.track_s, self.track_n * span / max(self._win_n, 1))
        lags = [x_now - (lo + 0.5 * span)]
        while lags[-1] / 2 >= shortest:
            lags.append(lags[-1] / 2)
        slopes: list[float] = []
        heads: list[float] = []
        for lag in lags:
            s = self._hull_slope(xs, ys, x_now - lag, slopes[-1] if slopes else self._s_fit)
            slopes.append(s)
            heads.append(float(np.min(ys - s * xs)) + s * x_now)
        for j in range(len(lags)):
            if all(heads[k] - heads[j] <= self.agree_s for k in range(j + 1, len(lags))):
                return slopes[j]
        return slopes[-1]

    @staticmethod
    def _hull_slope(xs: np.ndarray, ys: np.ndarray, x_eval: float, s_start: float) -> float:
        """Slope of the lower hull's edge over ``x_eval``.

        Walks the hull from the point that supports the previous slope, one vertex per
        step (gift wrapping, vectorized): the previous fit is close, so this takes one
        or two O(n) steps where building the whole hull in Python would take O(n) loops.
        """
        if xs.size < 2 or xs.max() == xs.min():
            return 0.0
        p = int(np.argmin(ys - s_start * xs))
        with np.errstate(divide="ignore", invalid="ignore"):
            for _ in range(xs.size):
                chord = (ys - ys[p]) / (xs - xs[p])
                right, left = xs > xs[p], xs < xs[p]
                if xs[p] <= x_eval and right.any():
                    q = int(np.argmin(np.where(right, chord, np.inf)))  # next vertex to the right
                    if xs[q] >= x_eval:
                        return float(chord[q])
                elif left.any():
                    q = int(np.argmax(np.where(left, chord, -np.inf)))  # next vertex to the left
                    if xs[q] <= x_eval or not right.any():
                        return float(chord[q])
                else:  # p is the leftmost point and x_eval lies left of it
                    return float(np.min(np.where(right, chord, np.inf)))
                p = q
        return 0.0

    def state(self) -> ClockState:
        with self._lock:
            p50, p99, dmax = self._delays_ms()
            if not self._has_epoch:
                return ClockState("fit", "empty", False, 0.0, 0.0, 0.0, 0.0, 0.0, 0, 0, self.fallbacks, 0, 0.0,
                                  "clock: no samples yet")
            drift = (1.0 / (1.0 + self._s) - 1.0) * 1e6
            offset = self._out_last * 1e-9 - self._d_last / self.hz
            phase = "tracking" if self._weight >= 1.0 else "warmup"
            ok = phase == "tracking" and abs(drift) <= self.max_drift_ppm
            if abs(drift) > self.max_drift_ppm:
                msg = (f"clock: device clock off by {drift:+.0f} ppm, more than a crystal drifts: "
                       f"is its rate ({self.hz:g} Hz) right?")
            elif phase == "warmup":
                msg = f"clock: warming up, drift not yet known ({self._span:.1f} s of data)"
            else:
                msg = f"clock: offset {offset:+.6f} s, drift {drift:+.1f} ppm, delay p50 {p50:.2f} / p99 {p99:.2f} ms"
            if self.resets:
                msg += f"; {self.resets} reset(s), last: {self._reset_note}"
            return ClockState("fit", phase, ok, offset, drift, p50, p99, dmax, self.samples, self.reordered,
                              self.fallbacks, self.resets, self._span, msg)


_UNIT_HZ = {"ns": 1e9, "us": 1e6, "ms": 1000.0, "seq": None, "igtl": 1.0}


def mapper_for(info: DeviceInfo, **options) -> TimeMapper:
    """The mapper for a device's clock, from what its driver reported at open().

    ``device_clock`` names the unit first: "us_u32" (IMU microseconds), "seq_u32" or
    "seq_u32@<rate>" (Net F/T rdt_sequence), "ms_monotonic" (V4L2: already the host
    clock), "ms_pts" (video file), "igtl_s" / "ns_igtl" (OpenIGTLink header time), None
    (no clock: receive time). Any other "<unit>_<name>" (e.g. "ms_msmf", a capture
    backend whose frame times are of unknown origin) is fitted like a device clock.
    ``options`` go to :class:`ClockMapper` (window_s, track_s, ...).
    """
    clock = info.device_clock
    if clock is None:
        return NaiveClock()
    name, _, rate = str(clock).partition("@")
    hz = info.device_clock_hz
    if not hz and rate:
        try:
            hz = float(rate)
        except ValueError:
            raise ConfigError(f"{info.source}: device clock {clock!r} has no valid rate after '@'") from None
    unit = name.split("_")[0]
    if "igtl" in name.split("_"):
        # Many OpenIGTLink senders leave the header time at 0: that means "no time".
        options = {"zero_means_unset": True, **options}
    if unit not in _UNIT_HZ:
        raise ConfigError(f"{info.source}: unknown device clock {clock!r}; expected us_u32, seq_u32@<rate>, "
                          "ms_monotonic, ms_pts, igtl_s, ns_igtl or none")
    hz = hz or _UNIT_HZ[unit]
    if not hz:
        raise ConfigError(f"{info.source}: sequence clock {clock!r} needs its output rate: "
                          "set device_clock_hz (the Net F/T comrdtrate)")
    if name == "ms_monotonic":
        return HostClock(hz)
    wrap = info.device_clock_wrap or (2**32 if name.endswith("_u32") else None)
    return ClockMapper(hz, wrap=wrap, **options)
