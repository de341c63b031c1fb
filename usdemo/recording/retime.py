"""Re-timing a finished recording: the clock fit again, over the whole session.

While recording, each sample's time (``t_ns``) comes from a causal fit: the lower
envelope of (device time, receive time - device time) over the last 30 s, so a sample
is stamped from the samples *before* it only, and the fit still moves as the window
slides. After the recording every sample's neighbours on both sides are known, and a
recording keeps each sample's raw ``device_t`` and ``recv_ns``: the same envelope fitted
over windows centred on each sample is steadier (twice the points, no look-ahead gap,
no warm-up at the start).

The method (the live one's, non-causal): per device-clock epoch (a jump larger than
``max_jump_s`` starts a new one, as live), the lowest point of each ``block_s`` block;
in windows of ``window_s`` centred every ``window_s / 4``, the lower hull's edge over
the window centre gives the slope (Moon, Skelly & Towsley 1999) and the line is lowered
onto the window's points; between window centres the two neighbouring lines are blended
linearly, so a drift that changes slowly (a crystal warming up) is followed without
steps. The refined time is never later than the receive time. A constant latency (the
smallest transport delay) stays invisible, as to any clock fit: temporal calibration
(``lag_ms``, subtracted as live) removes that.

:func:`retime` keeps the live estimate in ``/<stream>/t_ns_live`` (written once, never
overwritten) and writes the refined times into ``/<stream>/t_ns``, so every reader uses
them; ``/<stream>/device_t`` and ``recv_ns`` are never changed. It always fits from the
raw columns, so running it again (after an interruption, say) gives the same result.
"""

from __future__ import annotations

import ast
import dataclasses
import json
import math
from pathlib import Path

import h5py
import numpy as np

from usdemo.errors import RecordingError
from usdemo.recording.reader import Recording
from usdemo.recording.schema import DEVICE_T_MISSING, read_attr

# Ticks per second by the unit named first in a stream's device_clock attribute
# (usdemo.acquire.clock.mapper_for's table; "seq" clocks count samples at the stream's rate).
_UNIT_HZ = {"ns": 1e9, "us": 1e6, "ms": 1e3, "igtl": 1.0}
_HOST_CLOCKS = ("ms_monotonic",)  # already the host clock (V4L2 buffer times): nothing to refit


@dataclasses.dataclass
class StreamRetime:
    stream: str
    samples: int  # samples re-timed (with a device time)
    kept: int  # samples without a usable device time: their live time kept
    epochs: int  # stretches of device time between clock resets
    drift_ppm: float  # fitted over the whole session
    change_p50_ms: float  # |refined - live|
    change_p99_ms: float
    change_max_ms: float
    error_live_p99_ms: float = math.nan  # simulated recordings: against the true times
    error_p99_ms: float = math.nan
    error_live_p50_ms: float = math.nan
    error_p50_ms: float = math.nan

    def line(self) -> str:
        text = (f"{self.stream}: {self.samples} samples re-timed ({self.kept} kept live), drift {self.drift_ppm:+.1f} ppm, "
                f"change p50 {self.change_p50_ms:.3f} / p99 {self.change_p99_ms:.3f} ms")
        if not math.isnan(self.error_p99_ms):
            text += (f"; error vs truth p50/p99 {self.error_live_p50_ms:.3f}/{self.error_live_p99_ms:.3f} ms live -> "
                     f"{self.error_p50_ms:.3f}/{self.error_p99_ms:.3f} ms")
        return text


@dataclasses.dataclass
class RetimeResult:
    path: Path
    streams: dict[str, StreamRetime]
    written: bool


def _clock_of(stream) -> tuple[str, float | None, int | None]:
    clock = str(stream.attrs.get("device_clock") or "")
    name, _, rate = clock.partition("@")
    hz = stream.attrs.get("device_clock_hz")
    if not hz:
        unit = name.split("_")[0]
        hz = _UNIT_HZ.get(unit)
        if unit == "seq":
            hz = float(rate) if rate else stream.nominal_rate_hz or None
    wrap = stream.attrs.get("device_clock_wrap") or (2**32 if name.endswith("_u32") else None)
    return name, (float(hz) if hz else None), (int(wrap) if wrap else None)


def _device_ticks(raw: np.ndarray, wrap: int | None) -> tuple[np.ndarray, np.ndarray]:
    """(valid mask, unwrapped ticks relative to the first valid one, as float64)."""
    if raw.dtype.kind in "iu":
        ok = raw != DEVICE_T_MISSING
        ticks = raw.astype(np.int64)
    else:
        with np.errstate(invalid="ignore"):
            ok = np.isfinite(raw)
        ticks = raw
    if wrap is not None:
        with np.errstate(invalid="ignore"):
            ok &= (raw >= 0) & (raw < wrap)
    idx = np.flatnonzero(ok)
    if idx.size == 0:
        return ok, np.zeros(0)
    v = ticks[idx]
    if wrap is not None:
        v = v.astype(np.int64)
        step = np.diff(v) % wrap
        step[step >= wrap // 2] -= wrap
        v = np.concatenate(([0], np.cumsum(step)))
    else:
        v = v - v[0]  # integers stay exact until here (ns since 1970 need 61 bits)
    return ok, np.asarray(v, dtype=np.float64)


def _lower_hull(x: np.ndarray, y: np.ndarray) -> np.ndarray:
    """Indices of the lower convex hull of points sorted by x (Andrew's monotone chain)."""
    hull: list[int] = []
    for i in range(len(x)):
        while len(hull) >= 2:
            a, b = hull[-2], hull[-1]
            if (y[b] - y[a]) * (x[i] - x[a]) >= (y[i] - y[a]) * (x[b] - x[a]):
                hull.pop()
            else:
                break
        hull.append(i)
    return np.asarray(hull, dtype=np.int64)


def _window_line(bx: np.ndarray, by: np.ndarray, centre: float) -> tuple[float, float]:
    """(intercept, slope) of the lower-hull edge over ``centre``, lowered onto the points."""
    if bx.size < 2 or bx[-1] == bx[0]:
        return float(by.min()) if by.size else 0.0, 0.0
    h = _lower_hull(bx, by)
    hx, hy = bx[h], by[h]
    k = int(np.clip(np.searchsorted(hx, centre) - 1, 0, len(hx) - 2))
    slope = float((hy[k + 1] - hy[k]) / (hx[k + 1] - hx[k]))
    return float(np.min(by - slope * bx)), slope


def fit_envelope(x_s: np.ndarray, z_s: np.ndarray, *, window_s: float = 60.0, block_s: float = 0.05) -> tuple[np.ndarray, float]:
    """The lower envelope of z over x (both seconds), evaluated at every x; and the overall slope.

    Points need not be sorted. ``z = receive - device`` time, so the envelope is the
    device-to-host offset plus the smallest delay, and its slope the drift.
    """
    order = np.argsort(x_s, kind="stable")
    xs, zs = x_s[order], z_s[order]
    # lowest point per block: the envelope rests on these (and the hull gets small)
    block = np.floor((xs - xs[0]) / block_s).astype(np.int64)
    starts = np.flatnonzero(np.r_[True, block[1:] != block[:-1]])
    mins = np.minimum.reduceat(zs, starts)
    ends = np.r_[starts[1:], len(zs)]
    arg = np.array([s + int(np.argmin(zs[s:e])) for s, e in zip(starts, ends)], dtype=np.int64)
    bx, by = xs[arg], mins
    lo, hi = float(xs[0]), float(xs[-1])
    span = hi - lo
    _, overall = _window_line(bx, by, lo + 0.5 * span)
    if span <= window_s:
        a, s = _window_line(bx, by, lo + 0.5 * span)
        env = a + s * x_s
        return np.minimum(env, z_s), overall
    step = window_s / 4
    centres = np.arange(lo + window_s / 2, hi - window_s / 2 + step, step)
    centres = np.clip(centres, lo + window_s / 2, hi - window_s / 2)
    lines = []
    for c in centres:
        m = (bx >= c - window_s / 2) & (bx <= c + window_s / 2)
        lines.append(_window_line(bx[m], by[m], c))
    a = np.array([ln[0] for ln in lines])
    s = np.array([ln[1] for ln in lines])
    # each sample: the two neighbouring windows' lines, blended by distance to their centres
    j = np.clip(np.searchsorted(centres, x_s) - 1, 0, len(centres) - 1)
    j2 = np.minimum(j + 1, len(centres) - 1)
    gap = centres[j2] - centres[j]
    w = np.where(gap > 0, np.clip((x_s - centres[j]) / np.where(gap > 0, gap, 1.0), 0.0, 1.0), 0.0)
    env = (1 - w) * (a[j] + s[j] * x_s) + w * (a[j2] + s[j2] * x_s)
    return np.minimum(env, z_s), overall  # a time is never later than its receive time


def _lags_ns(rec: Recording) -> dict[str, int]:
    text = rec.attrs.get("temporal_calibration_ms")
    if not text:
        return {}
    try:
        lags = ast.literal_eval(str(text))
    except (ValueError, SyntaxError):
        return {}
    return {str(k): int(round(float(v) * 1e6)) for k, v in dict(lags).items()}


def refit_stream(stream, *, lag_ns: int = 0, window_s: float = 60.0, max_jump_s: float = 1.0) -> tuple[np.ndarray, dict] | None:
    """Refined t_ns for one stream (int64), or None when it has no device clock to refit."""
    name, hz, wrap = _clock_of(stream)
    if stream.device_t is None or stream.recv_ns is None or not hz or name in _HOST_CLOCKS or len(stream) < 2:
        return None
    live = stream_live_t(stream)
    ok, ticks = _device_ticks(np.asarray(stream.device_t), wrap)
    if ticks.size < 2:
        return None
    recv = np.asarray(stream.recv_ns, dtype=np.int64)[ok]
    r0 = int(recv[0])
    x = ticks / hz
    z = (recv - r0) * 1e-9 - x
    # device clock resets: z jumps by more than max_jump_s between consecutive samples
    cut = np.flatnonzero(np.abs(np.diff(z)) > max_jump_s) + 1
    bounds = np.r_[0, cut, len(z)]
    refined = np.empty(len(z), dtype=np.int64)
    slopes = []
    for lo, hi in zip(bounds[:-1], bounds[1:]):
        if hi - lo < 2:
            refined[lo:hi] = recv[lo:hi]
            continue
        env, slope = fit_envelope(x[lo:hi], z[lo:hi], window_s=window_s)
        slopes.append((hi - lo, slope))
        # ns from seconds relative to r0: float64 holds these to well under 1 ns for days
        refined[lo:hi] = r0 + np.round((x[lo:hi] + env) * 1e9).astype(np.int64)
    refined = np.minimum(refined, recv) - lag_ns
    out = live.copy()
    out[ok] = refined
    n = sum(k for k, _ in slopes)
    drift_s = sum(k * s for k, s in slopes) / n if n else 0.0
    info = {"samples": int(ok.sum()), "kept": int((~ok).sum()), "epochs": len(bounds) - 1,
            "drift_ppm": (1.0 / (1.0 + drift_s) - 1.0) * 1e6 if drift_s > -1 else math.nan}  # as ClockState
    return out, info


def stream_live_t(stream) -> np.ndarray:
    """The live (recorded) estimate of a stream's times: ``t_ns_live`` once re-timed, else ``t_ns``."""
    group = stream._group
    if "t_ns_live" in group:
        return np.asarray(group["t_ns_live"][: len(stream)], dtype=np.int64)
    return np.asarray(stream.t_ns, dtype=np.int64)


def _p(values: np.ndarray, q: float) -> float:
    return float(np.percentile(values, q)) if values.size else math.nan


def retime(path, *, write: bool = True, window_s: float = 60.0) -> RetimeResult:
    """Refit every stream's clock over the whole recording; write the refined t_ns (see the module doc)."""
    path = Path(path)
    results: dict[str, StreamRetime] = {}
    refined: dict[str, np.ndarray] = {}
    from usdemo.recording.recover import _assert_no_live_writer

    if path.exists():
        _assert_no_live_writer(path)  # a running recorder holds a lock on its file
    with Recording.open(path) as rec:
        if rec.live:
            raise RecordingError(f"{path}: the file is marked as still being written (its writer crashed): "
                                 f"run `usdemo recover {path}` first")
        lags = _lags_ns(rec)
        truth = rec.sim_truth() or {}
        for name in rec.streams:
            s = rec.stream(name)
            fitted = refit_stream(s, lag_ns=lags.get(name, 0), window_s=window_s)
            if fitted is None:
                continue
            new, info = fitted
            live = stream_live_t(s)
            change = np.abs(new - live) * 1e-6
            r = StreamRetime(name, info["samples"], info["kept"], info["epochs"], info["drift_ppm"],
                             _p(change, 50), _p(change, 99), float(change.max()) if change.size else math.nan)
            true = truth.get(name, {}).get("true_t_ns")
            if true is not None and len(true) == len(new):
                e_live, e_new = np.abs(live - true) * 1e-6, np.abs(new - true) * 1e-6
                r.error_live_p50_ms, r.error_live_p99_ms = _p(e_live, 50), _p(e_live, 99)
                r.error_p50_ms, r.error_p99_ms = _p(e_new, 50), _p(e_new, 99)
            results[name] = r
            refined[name] = new
    if write and refined:
        _write(path, refined, results, window_s)
    return RetimeResult(path, results, write and bool(refined))


def _write(path: Path, refined: dict[str, np.ndarray], results: dict[str, StreamRetime], window_s: float) -> None:
    try:
        f = h5py.File(path, "r+")
    except OSError as exc:
        raise RecordingError(f"{path}: cannot open the recording for writing ({str(exc).splitlines()[0]}): "
                             "check it is not open in another program and that the file is writable") from None
    with f:
        for name, new in refined.items():
            g = f[name]
            if "t_ns_live" not in g:  # the live estimate is kept once, before anything is changed
                g.create_dataset("t_ns_live", data=g["t_ns"][...], chunks=g["t_ns"].chunks, maxshape=(None,))
                f.flush()
            g["t_ns"][: len(new)] = new
            g.attrs["retimed"] = json.dumps({"method": "whole-session lower envelope", "window_s": window_s,
                                             "drift_ppm": results[name].drift_ppm, "samples": results[name].samples})
        f.flush()


def retimed(stream) -> dict | None:
    """What :func:`retime` recorded about a stream, or None if it was never re-timed."""
    text = stream.attrs.get("retimed")
    return json.loads(read_attr(text)) if text else None
