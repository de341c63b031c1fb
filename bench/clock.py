"""Timestamp error of the clock mapping against naive receive-time stamping.

Synthetic streams, no devices: a device clock 1 s ahead of the host and 100 ppm fast,
each sample (or datagram) delayed by a uniform 0.1-8 ms on its way to the host, as in
usdemo.sim.devices.faults.Faults. Error = corrected time - true acquisition time.
Prints p50 / p99 / max of |error| in ms per stream kind and estimator (over the
whole stream, warm-up included, and after the first 10 s), the error after a drift
change, and update throughput. Figures, not pass/fail.

    .venv/bin/python bench/clock.py [--duration 120] [--seed 0]
"""

from __future__ import annotations

import argparse
import time

import numpy as np

import _common  # noqa: F401  this checkout's usdemo first
from usdemo.acquire.clock import ClockMapper, NaiveClock
from usdemo.sim.devices.faults import Faults

T0_NS = 5_000_000_000_000  # an arbitrary host monotonic time for the scan start


def stream(rate_hz, duration_s, *, per_datagram=1, clock="us", drift_ppm=100.0, offset_s=1.0,
           delay_ms=(0.1, 8.0), fifo=False, drift_change=None, seed=0):
    """(raw device_t, recv_ns, true_ns) in arrival order.

    Samples are taken on the device's own clock ticks. A datagram leaves with its last
    record. ``fifo`` keeps arrival order (one serial link: no overtaking); otherwise
    every sample's delay is independent and late ones are overtaken (UDP-like).
    ``drift_change`` = (at_s, new_ppm) changes the device clock's rate mid-stream.
    """
    faults = Faults(clock_offset_s=offset_s, drift_ppm=drift_ppm, delay_min_ms=delay_ms[0],
                    delay_max_ms=delay_ms[1], seed=seed)
    n = int(rate_hz * duration_s)
    k = np.arange(n)
    device_s = offset_s + k / rate_hz
    true_s = faults.true_time_s(device_s)
    if drift_change is not None:
        at_s, new_ppm = drift_change
        at_dev = faults.device_time_s(at_s)
        late = device_s > at_dev
        true_s[late] = at_s + (device_s[late] - at_dev) / (1.0 + new_ppm * 1e-6)
    group = k // per_datagram
    sent = true_s[np.minimum((group + 1) * per_datagram - 1, n - 1)]
    recv_s = sent + faults.delay_s(faults.rng(7), int(group[-1]) + 1)[group]
    if fifo:
        recv_s = np.maximum.accumulate(recv_s)
    recv = T0_NS + np.rint(recv_s * 1e9).astype(np.int64)
    true = T0_NS + np.rint(true_s * 1e9).astype(np.int64)
    if clock == "us":
        raw = np.rint(device_s * 1e6).astype(np.int64) % 2**32
    else:  # seq: the record counter is the clock, at the device's output rate
        raw = (np.int64(2**32 - n // 2) + k) % 2**32  # wraps mid-stream
    order = np.argsort(recv, kind="stable")
    return raw[order], recv[order], true[order]


class MinFitMapper(ClockMapper):
    """The alternative estimator: least squares through the block minima, refitted on
    the lower half of its own residuals three times (a robust lower-envelope line)."""

    def _fit_slope(self, xs, ys, x_now, lo, span):
        if xs.size < 3 or span == 0:
            return 0.0
        keep = np.ones(xs.size, bool)
        slope = 0.0
        for _ in range(3):
            slope, icept = np.polyfit(xs[keep], ys[keep], 1)
            resid = ys - (icept + slope * xs)
            keep = resid <= np.median(resid[keep])
            if keep.sum() < 3:
                break
        return float(slope)


def mapper(kind, rate_hz, clock, **options):
    if kind == "naive":
        return NaiveClock()
    hz = 1e6 if clock == "us" else rate_hz
    return (MinFitMapper if kind == "minfit" else ClockMapper)(hz, wrap=2**32, **options)


ESTIMATORS = {
    "naive (receive time)": ("naive", {}),
    "hull, adaptive (default)": ("fit", {}),
    "hull, window middle (Moon)": ("fit", {"track_s": 1e9}),
    "hull, recent edge (3 s back)": ("fit", {"agree_s": 1e-12}),
    "minfit (LS on block minima)": ("minfit", {}),
}


def errors_ms(kind, rate_hz, clock, raw, recv, true, batch=100, **options):
    m = mapper(kind, rate_hz, clock, **options)
    out = np.concatenate([m.map_batch(raw[i:i + batch], recv[i:i + batch]) for i in range(0, raw.size, batch)])
    return np.abs(out - true) * 1e-6


def row(label, err, steady):
    p50, p99 = np.percentile(err, [50, 99])
    late = err[steady]
    return (f"  {label:<30} p50 {p50:6.3f}  p99 {p99:6.3f}  max {err.max():6.3f}"
            f"  | after 10 s: p99 {np.percentile(late, 99):6.3f}  max {late.max():6.3f} ms")


def accuracy(duration_s, seed):
    cases = [
        ("IMU-like: 200 Hz, us_u32, serial FIFO", dict(rate_hz=200, clock="us", fifo=True)),
        ("F/T-like: 1000 Hz, seq, 10 records/datagram", dict(rate_hz=1000, clock="seq", per_datagram=10)),
        ("7000 Hz, seq, independent delays (reordered)", dict(rate_hz=7000, clock="seq")),
        ("7000 Hz, seq, 40 records/datagram", dict(rate_hz=7000, clock="seq", per_datagram=40)),
        ("7000 Hz, seq, one FIFO link", dict(rate_hz=7000, clock="seq", fifo=True)),
        ("30 Hz, sparse (video-file PTS, OpenIGTLink)", dict(rate_hz=30, clock="seq")),
    ]
    for title, case in cases:
        raw, recv, true = stream(duration_s=duration_s, seed=seed, **case)
        print(f"{title}  ({raw.size} samples, {duration_s:g} s, 100 ppm, 1 s offset, 0.1-8 ms delay)")
        steady = true - T0_NS >= 10_000_000_000
        for label, (kind, options) in ESTIMATORS.items():
            print(row(label, errors_ms(kind, case["rate_hz"], case["clock"], raw, recv, true, **options), steady))


def drift_change(duration_s, seed):
    at = duration_s / 2
    for new in (50.0, 0.0, -100.0):
        raw, recv, true = stream(200, duration_s, fifo=True, drift_change=(at, new), seed=seed)
        t = (true - T0_NS) * 1e-9
        print(f"drift change 100 -> {new:+g} ppm at {at:g} s (IMU-like), |error| by time after the change")
        for label, (kind, options) in ESTIMATORS.items():
            err = errors_ms(kind, 200, "us", raw, recv, true, **options)
            parts = []
            for a, b in ((0, 5), (5, 15), (15, 30), (30, 60)):
                sel = (t >= at + a) & (t < at + b)
                if sel.any():
                    parts.append(f"{a:>2}-{b:<2} s max {err[sel].max():6.3f}")
            print(f"  {label:<30} " + "  ".join(parts))


def best_of(runs, work):
    """Shortest of a few runs: other processes on the machine only ever add time."""
    times = []
    for _ in range(runs):
        t = time.perf_counter()
        work()
        times.append(time.perf_counter() - t)
    return min(times)


def throughput(seed, seconds=20):
    raw, recv, _ = stream(7000, seconds, clock="seq", seed=seed)
    raw_l, recv_l = raw.tolist(), recv.tolist()
    print(f"throughput at 7000 Hz ({raw.size} samples, best of 3):")

    def one_by_one():
        m = ClockMapper(7000.0, wrap=2**32)
        for d, r in zip(raw_l, recv_l):
            m.update(d, r)

    dt = best_of(3, one_by_one)
    print(f"  update() one by one      {raw.size / dt:12,.0f} samples/s ({dt / seconds * 100:.1f}% of one core)")
    for batch in (10, 100, 1000):
        def batches():
            m = ClockMapper(7000.0, wrap=2**32)
            for i in range(0, raw.size, batch):
                m.map_batch(raw[i:i + batch], recv[i:i + batch])

        dt = best_of(3, batches)
        print(f"  map_batch({batch:>4} per call)  {raw.size / dt:12,.0f} samples/s ({dt / seconds * 100:.1f}% of one core)")


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--duration", type=float, default=120.0, help="stream length in seconds")
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args()
    accuracy(args.duration, args.seed)
    drift_change(args.duration, args.seed)
    throughput(args.seed)


if __name__ == "__main__":
    main()
