"""Training pairs for the move objectives: (S_t, P_t, F_t) and a move to (P', F') -> y'.

A pair is two labelled frames a (the anchor: its image and its state) and b (where the
probe went: its pose, its wrench and its label) of **one recording**, so of one subject,
whose difference lies within the guidance bound: geodesic angle <= ``deg``, force change
<= ``force_n``, torque change <= ``force_n * lever_m``, and b pressing with at least
``fz_min``. Either order counts (before and after, good to bad and bad to good): the pairs
cover the moves guidance scores, not only the sonographer's own corrections.

Each epoch every anchor draws one partner (two for the ranking loss) from the frames
within its bound, and stays where it is (b = a, the paper's own sample) with probability
``stay``; the draws come from (seed, epoch) alone, so a resumed run draws the same pairs.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import torch

from usdemo.model.data import LabelledFrames
from usdemo.model.sensitivity import MOVE_DEG, MOVE_FORCE_N, MOVE_FZ_MIN_N, MOVE_LEVER_M

STAY_FRACTION = 0.25
RANK_WEIGHT = 0.3  # at 1.0 the ranking term drove the small preset's branch and head dead in the first epoch


@dataclasses.dataclass(frozen=True)
class PairBound:
    deg: float = MOVE_DEG
    force_n: float = MOVE_FORCE_N
    lever_m: float = MOVE_LEVER_M
    fz_min: float = MOVE_FZ_MIN_N


@dataclasses.dataclass
class PairTable:
    """For anchor k (frame row ``anchors[k]``), its partners are rows ``partners[indptr[k]:indptr[k+1]]``."""

    anchors: np.ndarray  # (A,) int64 rows of the LabelledFrames
    indptr: np.ndarray  # (A + 1,) int64
    partners: np.ndarray  # (P,) int64 rows

    def count(self, k: int) -> int:
        return int(self.indptr[k + 1] - self.indptr[k])

    @property
    def counts(self) -> np.ndarray:
        return np.diff(self.indptr)


def within_bound(pose_a: np.ndarray, wrench_a: np.ndarray, pose_b: np.ndarray, wrench_b: np.ndarray,
                 bound: PairBound = PairBound()) -> np.ndarray:
    """(A, B) bool: may the probe go from state a to state b in one proposal?"""
    dot = np.abs(np.asarray(pose_a, np.float64) @ np.asarray(pose_b, np.float64).T)
    ok = dot >= math.cos(math.radians(bound.deg) / 2.0) - 1e-9
    d = np.asarray(wrench_b, np.float64)[None, :, :6] - np.asarray(wrench_a, np.float64)[:, None, :6]
    ok &= np.einsum("abi,abi->ab", d[..., :3], d[..., :3]) <= bound.force_n ** 2
    ok &= np.einsum("abi,abi->ab", d[..., 3:], d[..., 3:]) <= (bound.force_n * bound.lever_m) ** 2
    ok &= (np.asarray(wrench_b)[:, 2] >= bound.fz_min)[None, :]
    return ok


def pair_table(frames: LabelledFrames, rows, bound: PairBound = PairBound(), chunk: int = 512) -> PairTable:
    """Every anchor in ``rows`` (in that order) with its partners among ``rows`` of the same
    recording, itself excluded."""
    rows = np.asarray(rows, dtype=np.int64)
    found: dict[int, np.ndarray] = {}
    for source in np.unique(frames.source[rows]):
        mine = rows[frames.source[rows] == source]
        for start in range(0, len(mine), chunk):
            a = mine[start:start + chunk]
            ok = within_bound(frames.pose[a], frames.wrench[a], frames.pose[mine], frames.wrench[mine], bound)
            ok[np.arange(len(a)), np.arange(start, start + len(a))] = False
            for k, r in enumerate(a):
                found[int(r)] = mine[ok[k]]
    lists = [found[int(r)] for r in rows]
    indptr = np.concatenate([[0], np.cumsum([len(x) for x in lists])]).astype(np.int64)
    partners = np.concatenate(lists).astype(np.int64) if lists else np.zeros(0, np.int64)
    return PairTable(rows, indptr, partners)


def draw_partners(table: PairTable, rng: np.random.Generator, stay: float = STAY_FRACTION) -> np.ndarray:
    """One partner row per anchor: itself with probability ``stay`` (or where it has none), else uniform."""
    counts = table.counts
    pick = np.floor(rng.random(len(counts)) * np.maximum(counts, 1)).astype(np.int64)
    stays = (rng.random(len(counts)) < stay) | (counts == 0)
    moved = table.partners[np.minimum(table.indptr[:-1] + pick, max(len(table.partners) - 1, 0))] if len(table.partners) \
        else table.anchors
    return np.where(stays, table.anchors, moved)


class MoveDataset(torch.utils.data.Dataset):
    """Pairs over a :class:`~usdemo.model.frames.QualityDataset`'s rows, one anchor an item.

    Items are ``(S_a, P_b, F_b, y_b, row_a, P_a, F_a)``; with ``ranked`` every anchor gives
    two pairs, laid out as the batch's first half (partners 1) and second half (partners 2),
    the images once (the model repeats their embedding). ``set_epoch`` draws new partners.
    """

    def __init__(self, base, table: PairTable, seed: int = 0, stay: float = STAY_FRACTION, ranked: bool = False):
        if not np.array_equal(table.anchors, base.rows):
            raise ValueError("the pair table's anchors must be the dataset's rows, in order")
        self.base, self.table = base, table
        self.frames, self.rows = base.frames, base.rows
        self.seed, self.stay, self.ranked = int(seed), float(stay), bool(ranked)
        self.set_epoch(0)

    @property
    def cache(self):
        return self.base.cache

    def set_epoch(self, epoch: int) -> None:
        rng = np.random.default_rng([self.seed, 7919, int(epoch)])
        self.partner = draw_partners(self.table, rng, self.stay)
        self.partner2 = draw_partners(self.table, rng, self.stay) if self.ranked else None

    def labels_of(self, rows: np.ndarray) -> np.ndarray:
        """The labels the model is scored against for anchor rows ``rows``: their partners'."""
        where = np.searchsorted(self.rows, rows) if np.all(np.diff(self.rows) > 0) else \
            np.array([np.flatnonzero(self.rows == r)[0] for r in rows])
        return self.frames.label[self.partner[where]]

    def __len__(self) -> int:
        return len(self.rows)

    def __getitems__(self, indices):
        idx = np.asarray(indices, dtype=np.int64)
        a = self.rows[idx]
        b = self.partner[idx]
        if self.ranked:
            b = np.concatenate([b, self.partner2[idx]])
            a_state = np.concatenate([a, a])
        else:
            a_state = a
        f = self.frames
        return (
            torch.from_numpy(self.base._pixels(a)),
            torch.from_numpy(f.pose[b]),
            torch.from_numpy(f.wrench[b]),
            torch.from_numpy(f.label[b]),
            torch.from_numpy(a),
            torch.from_numpy(f.pose[a_state]),
            torch.from_numpy(f.wrench[a_state]),
        )

    def __getitem__(self, i):
        items = self.__getitems__([i])
        return tuple(t[0] for t in items)


def rank_loss(logits: torch.Tensor, y: torch.Tensor) -> torch.Tensor:
    """Ranking between the two moves of one image (the batch's halves): where one leads to a
    good frame and the other to a bad one, softplus(-(z_good - z_bad)) on the log-odds z; 0
    when no anchor's two moves differ."""
    z = (logits[:, 1] - logits[:, 0]).float()
    half = len(z) // 2
    za, zb, ya, yb = z[:half], z[half:2 * half], y[:half], y[half:2 * half]
    differ = ya != yb
    if not bool(differ.any()):
        return z.sum() * 0.0
    sign = torch.where(ya > yb, 1.0, -1.0)
    return torch.nn.functional.softplus(-sign * (za - zb))[differ].mean()
