"""Review of one recording: everyone's labels, the merge, and what to adjudicate (no Qt).

:class:`ReviewData` reads every annotator's journal and every other adjudicator's
decisions, merges them by majority vote (the core's default rule) and finds the frames
that need an adjudicator: those where the votes differ and those the vote left
undecided although someone labelled them. Consecutive such frames with the same votes
and the same decision form one :class:`Disagreement`, so a run of 40 disputed frames is
one line to decide, not 40. The reviewer's own decisions come live from their open
adjudication journal; everything else is re-read from disk when it changes (others may
be labelling while you review).
"""

from __future__ import annotations

import warnings
from dataclasses import dataclass

import numpy as np

from usdemo.annotate.edits import ABSENT
from usdemo.annotate.journal import JournalWarning
from usdemo.annotate.merge import UNDECIDED, VoteRule, adjudicate, merge
from usdemo.annotate.store import LabelStore, RecordingRef
from usdemo.runs import find_runs

SAID = {1: "1", 0: "0", -1: "–"}
# What each merge outcome means, in words a clinician reads; the precise term stays in tooltips.
PLAIN_SOURCE = {
    "unanimous": "everyone agrees",
    "majority": "most votes agree",
    "tie": "votes split evenly",
    "too-few-votes": "not enough votes yet",
    "incomplete": "someone has not labelled it",
    "adjudicated": "decided by the adjudicator",
    "adjudicators-disagree": "adjudicators disagree",
    "dawid-skene": "weighted by each annotator's accuracy",
    "uncertain": "too uncertain to decide",
}


@dataclass(frozen=True)
class Disagreement:
    start: int
    stop: int
    votes: tuple[int, ...]  # what each annotator said (-1 nothing), in ReviewData.names order
    reason: str  # the vote's source: majority, tie, too-few-votes
    merged: int  # the merged label now: 1, 0 or -1 undecided
    decided: bool  # an adjudicator decided it
    deciders: tuple[str, ...] = ()  # who decided these frames (two who disagree: both)

    @property
    def outcome(self) -> str:
        """What became of the run, naming who decided it: "decided 1 by chief", "open", "vote 0"."""
        if self.decided:
            who = f" by {' and '.join(self.deciders)}" if self.deciders else ""
            return (f"decided {self.merged}{who}" if self.merged != UNDECIDED
                    else f"adjudicators disagree ({', '.join(self.deciders)})")
        return "open" if self.merged == UNDECIDED else f"vote {self.merged}"

    def text(self, names: list[str]) -> str:
        frames = f"frame {self.start}" if self.stop - self.start == 1 else f"frames {self.start}–{self.stop - 1} ({self.stop - self.start})"
        said = " · ".join(f"{name} {SAID[v]}" for name, v in zip(names, self.votes))
        return f"{frames}   {self.reason}   {said}   → {self.outcome}"


class ReviewData:
    """Everyone's labels of one recording, merged, with the disagreements to adjudicate."""

    def __init__(self, store: LabelStore, ref: RecordingRef, adjudicator: str, rule: VoteRule | None = None):
        self.store, self.ref, self.adjudicator = store, ref, adjudicator
        self.rule = rule or VoteRule()
        self.names: list[str] = []
        self.matrix = np.full((ref.n_frames, 0), ABSENT, dtype=np.int8)
        self.vote = None
        self.result = None
        self.disagreements: list[Disagreement] = []
        self._others: tuple[list[str], np.ndarray] = ([], np.full((ref.n_frames, 0), ABSENT, dtype=np.int8))
        self._signature: tuple = ()
        self._decisions = np.full(ref.n_frames, ABSENT, dtype=np.int8)

    def _journals(self) -> list:
        folder = self.store.folder(self.ref.session_id)
        return sorted(folder.glob("*.jsonl")) + sorted((folder / "adjudication").glob("*.jsonl"))

    def signature(self) -> tuple:
        """Names, sizes and times of the journals: changes when anyone labels."""
        out = []
        for path in self._journals():
            try:
                st = path.stat()
            except OSError:
                continue
            out.append((path.name, path.parent.name, st.st_size, st.st_mtime_ns))
        return tuple(out)

    def reload(self) -> bool:
        """Re-read the journals from disk if any changed; True if something did."""
        signature = self.signature()
        if signature == self._signature and self.vote is not None:
            return False
        self._signature = signature
        with warnings.catch_warnings():
            # Someone labelling right now may be mid-line: that label shows at the next poll.
            warnings.simplefilter("ignore", JournalWarning)
            self.names, self.matrix = self.store.matrix(self.ref)
            others = [n for n in self.store.names(self.ref.session_id, "adjudicator") if n != self.adjudicator]
            self._others = self.store.matrix(self.ref, others, role="adjudicator")
        self.vote = merge(self.matrix, self.names, rule=self.rule) if self.names else None
        self.update(self._decisions)
        return True

    def update(self, decisions: np.ndarray) -> None:
        """The reviewer's own decisions changed: merge again (cheap: no file is read)."""
        self._decisions = np.asarray(decisions, dtype=np.int8).copy()
        if self.vote is None:
            self.result, self.disagreements = None, []
            return
        names, others = self._others
        matrix = np.concatenate([others, self._decisions[:, None]], axis=1)
        self.result = adjudicate(self.vote, matrix, names + [self.adjudicator])
        self.disagreements = self._runs()

    @property
    def to_adjudicate(self) -> np.ndarray:
        """Frames an adjudicator should look at (bool per frame)."""
        if self.vote is None:
            return np.zeros(self.ref.n_frames, dtype=bool)
        voted = (self.vote.n_good + self.vote.n_bad) > 0
        return self.vote.disputed | ((self.vote.labels == UNDECIDED) & voted)

    @property
    def needs_decision(self) -> np.ndarray:
        """Frames the vote left undecided although someone labelled them (bool per frame):
        what waits for the adjudicator. Disputed frames a majority settled are not in it."""
        if self.vote is None:
            return np.zeros(self.ref.n_frames, dtype=bool)
        voted = (self.vote.n_good + self.vote.n_bad) > 0
        return (self.vote.labels == UNDECIDED) & voted

    @property
    def open_runs(self) -> list[Disagreement]:
        """Disagreements still waiting for a decision: not decided, and not settled by the vote."""
        return [d for d in self.disagreements if not d.decided and d.merged == UNDECIDED]

    def agreement(self) -> dict | None:
        """The agreement report of the votes (as ``usdemo labels report`` gives it), or None
        when fewer than two people voted."""
        from usdemo.annotate.agreement import agreement_report

        if len(self.names) < 2:
            return None
        return agreement_report(self.matrix, self.names, pairs=False)

    @property
    def merged_labels(self) -> np.ndarray:
        if self.result is None:
            return np.full(self.ref.n_frames, UNDECIDED, dtype=np.int8)
        return self.result.labels

    def decided(self) -> np.ndarray:
        if self.result is None:
            return np.zeros(self.ref.n_frames, dtype=bool)
        return np.isin(self.result.source, ("adjudicated", "adjudicators-disagree"))

    def deciders(self, frame: int) -> tuple[str, ...]:
        """Who decided ``frame`` (the other adjudicators, then the reviewer), () when nobody did."""
        names, others = self._others
        said = list(others[frame]) + [self._decisions[frame]]
        return tuple(n for n, v in zip(names + [self.adjudicator], said) if v != ABSENT)

    def _decider_bits(self) -> np.ndarray:
        names, others = self._others
        matrix = np.concatenate([others, self._decisions[:, None]], axis=1) != ABSENT
        return (matrix.astype(np.int64) << np.arange(matrix.shape[1], dtype=np.int64)).sum(axis=1)

    def _runs(self) -> list[Disagreement]:
        mask = self.to_adjudicate
        if not mask.any():
            return []
        rows = self.matrix.astype(np.int64) + 1
        key = (rows * (3 ** np.arange(rows.shape[1]))).sum(axis=1) if rows.shape[1] else np.zeros(rows.shape[0], np.int64)
        decided = self.decided()
        key = key * 8 + (self.result.labels.astype(np.int64) + 1) * 2 + decided
        key = key * (1 << (len(self._others[0]) + 1)) + self._decider_bits()  # one run: the same people decided it
        key = np.where(mask, key, -1)
        out = []
        for start, stop in find_runs(key):
            if not mask[start]:
                continue
            out.append(Disagreement(
                start, stop, tuple(int(v) for v in self.matrix[start]), str(self.vote.source[start]),
                int(self.result.labels[start]), bool(decided[start]),
                self.deciders(start) if decided[start] else (),
            ))  # fmt: skip
        return out

    def next_open(self, after: int) -> int | None:
        """The first frame after ``after`` (wrapping) waiting for a decision and not decided."""
        todo = np.flatnonzero(self.needs_decision & ~self.decided())
        if todo.size == 0:
            return None
        later = todo[todo > after]
        return int(later[0] if later.size else todo[0])
