"""Runs of frames: the one finder of consecutive frames that share a value.

Label runs in the journal, disputed stretches in review, disagreement lines in the CLI
report and the gaps between recorded frames all ask the same question, so they share
this answer.
"""

from __future__ import annotations

import numpy as np


def find_runs(values, frames=None) -> list[tuple[int, int]]:
    """Maximal runs ``(start, stop)`` (positions, stop exclusive) of equal consecutive values.

    ``values`` is a 1-d array (or a sequence of hashable keys). When ``frames`` is given
    (ascending frame numbers, one per value), a run also ends where the frame numbers
    jump, so a run always covers consecutive frames.
    """
    if not isinstance(values, np.ndarray) or values.dtype == object:
        codes: dict = {}
        values = np.array([codes.setdefault(v, len(codes)) for v in values], dtype=np.int64)
    values = np.asarray(values)
    if values.ndim != 1:
        raise ValueError(f"find_runs wants a 1-d array, got shape {values.shape}")
    if values.size == 0:
        return []
    change = values[1:] != values[:-1]
    if frames is not None:
        frames = np.asarray(frames, dtype=np.int64)
        if frames.shape != values.shape:
            raise ValueError(f"find_runs: {frames.size} frame numbers for {values.size} values")
        change |= np.diff(frames) != 1
    edges = np.flatnonzero(change) + 1
    starts = np.concatenate(([0], edges))
    stops = np.concatenate((edges, [values.size]))
    return [(int(s), int(e)) for s, e in zip(starts, stops)]
