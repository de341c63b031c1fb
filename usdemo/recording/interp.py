"""Resampling independently sampled streams at chosen times (usable without a file).

Pose is interpolated by slerp (the short way round, whatever the signs of the
quaternions) and force linearly, between the two samples that bracket each query. Work is proportional to the number of queries (one binary search
each), not to the length of the stream, so an hour of 1 kHz force costs no more than
a minute of it once loaded.

Times are int64 nanoseconds. Sample times need not be sorted or unique (device
timestamps mapped onto the host clock can step back a little); they are sorted and,
for equal times, the last sample wins. Samples with non-finite values (and, for
quaternions, near-zero norm) are dropped first. Queries outside the sampled range take
the nearest end value; :func:`coverage` says which queries were inside.
"""

from __future__ import annotations

import dataclasses

import numpy as np

from usdemo.quaternion import canonical, slerp


@dataclasses.dataclass(frozen=True)
class Bracket:
    """For each query: the samples before/after it, the fraction between, and flags."""

    i0: np.ndarray
    i1: np.ndarray
    frac: np.ndarray
    inside: np.ndarray  # query within [t[0], t[-1]]
    span_ns: np.ndarray  # time between the two bracketing samples (0 outside the range)


def _as_ns(t) -> np.ndarray:
    t = np.asarray(t)
    if t.dtype.kind == "f":
        t = np.round(t)
    return np.atleast_1d(t.astype(np.int64, copy=False))


def prepare(t, values, *, quaternion: bool = False) -> tuple[np.ndarray, np.ndarray]:
    """Sorted unique sample times and the matching valid rows of ``values``.

    ``values`` keep their dtype (float32 from a file stays float32): only the rows a
    query uses are promoted to float64, which keeps an hour of 1 kHz force cheap.
    """
    t = _as_ns(t)
    values = np.asarray(values)
    if values.dtype.kind != "f":
        values = values.astype(np.float64)
    if len(t) != len(values):
        raise ValueError(f"{len(t)} times but {len(values)} samples")
    if len(t) == 0:
        return t, values
    flat = values.reshape(len(values), -1)
    good = None
    if not np.isfinite(flat).all():  # one cheap pass; the per-row mask only when needed
        good = np.isfinite(flat).all(axis=1)
    if quaternion:
        norm2 = np.einsum("ij,ij->i", flat, flat, dtype=np.float64)
        tiny = ~(norm2 > 1e-12)  # also catches the NaN rows
        if tiny.any():
            good = ~tiny if good is None else good & ~tiny
    if good is not None:
        t, values = t[good], values[good]
    if len(t) > 1 and not (t[1:] > t[:-1]).all():
        order = np.argsort(t, kind="stable")
        t, values = t[order], values[order]
        last_of_equal = np.append(t[1:] != t[:-1], True)
        t, values = t[last_of_equal], values[last_of_equal]
    return t, values


def bracket(t_query, t: np.ndarray) -> Bracket:
    """Locate each query in sorted unique sample times ``t`` (at least one sample)."""
    tq = _as_ns(t_query)
    n = len(t)
    if n == 0:
        raise ValueError("no samples to interpolate")
    inside = (tq >= t[0]) & (tq <= t[-1])
    if n == 1:
        zeros = np.zeros(len(tq), dtype=np.int64)
        return Bracket(zeros, zeros, np.zeros(len(tq)), inside, np.zeros(len(tq), dtype=np.int64))
    i1 = np.clip(np.searchsorted(t, tq, side="right"), 1, n - 1)
    i0 = i1 - 1
    span = t[i1] - t[i0]
    frac = np.clip((tq - t[i0]).astype(np.float64) / span, 0.0, 1.0)
    return Bracket(i0, i1, frac, inside, np.where(inside, span, 0))


def canonical_wxyz(q: np.ndarray) -> np.ndarray:
    """Unit quaternions with w >= 0 (q and -q are one rotation)."""
    return canonical(q, normalise=True)


def slerp_prepared(b: Bracket, q_wxyz: np.ndarray) -> np.ndarray:
    """Slerp between the bracketing quaternions (samples as :func:`prepare` returns them)."""
    return slerp(q_wxyz[b.i0], q_wxyz[b.i1], b.frac)


def lerp_prepared(b: Bracket, x: np.ndarray) -> np.ndarray:
    f = b.frac.reshape((-1,) + (1,) * (x.ndim - 1))
    return x[b.i0].astype(np.float64) * (1.0 - f) + x[b.i1].astype(np.float64) * f


def slerp_wxyz(t_query, t, q) -> np.ndarray:
    """Orientation at ``t_query`` (k,) from samples ``q`` (n, 4) w,x,y,z at times ``t``.

    Returns (k, 4) unit quaternions, w >= 0. Out-of-range queries hold the end value.
    """
    t, q = prepare(t, q, quaternion=True)
    return slerp_prepared(bracket(t_query, t), q)


def lerp(t_query, t, x) -> np.ndarray:
    """Linear interpolation of samples ``x`` (n, ...) at ``t_query``; (k, ...) float64."""
    t, x = prepare(t, x)
    return lerp_prepared(bracket(t_query, t), x)


def coverage(t_query, t, *, max_gap_ns: int | None = None) -> np.ndarray:
    """True where a query lies within the samples' time range (sorted ``t``) and, with
    ``max_gap_ns``, its two neighbouring samples are at most that far apart."""
    t = np.sort(_as_ns(t))
    if len(t) == 0:
        return np.zeros(len(_as_ns(t_query)), dtype=bool)
    b = bracket(t_query, t)
    ok = b.inside
    if max_gap_ns is not None:
        ok = ok & (b.span_ns <= max_gap_ns)
    return ok
