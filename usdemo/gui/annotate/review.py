"""Review mode of the Annotate tab: everyone's labels, the merge, and what to adjudicate.

:class:`ReviewData` (no Qt) reads every annotator's journal and every other
adjudicator's decisions, merges them by majority vote (the core's default rule) and
finds the frames that need an adjudicator: those where the votes differ and those the
vote left undecided although someone labelled them. Consecutive such frames with the
same votes and the same decision form one :class:`Disagreement`, so a run of 40
disputed frames is one line to decide, not 40. The reviewer's own decisions come live
from their open adjudication journal; everything else is re-read from disk when it
changes (others may be labelling while you review).
"""

from __future__ import annotations

import warnings
from dataclasses import dataclass

import numpy as np
from PySide6.QtCore import QAbstractTableModel, QModelIndex, Qt, Signal
from PySide6.QtGui import QColor
from PySide6.QtWidgets import QAbstractItemView, QCheckBox, QHBoxLayout, QHeaderView, QLabel, QPushButton, QTableView, QVBoxLayout, QWidget

from usdemo.annotate import ABSENT, UNDECIDED, JournalWarning, LabelStore, RecordingRef, VoteRule, adjudicate, merge
from usdemo.gui.annotate.timeline import COLOURS, UNDECIDED_COLOUR

SAID = {1: "1", 0: "0", -1: "–"}


@dataclass(frozen=True)
class Disagreement:
    start: int
    stop: int
    votes: tuple[int, ...]  # what each annotator said (-1 nothing), in ReviewData.names order
    reason: str  # the vote's source: majority, tie, too-few-votes
    merged: int  # the merged label now: 1, 0 or -1 undecided
    decided: bool  # an adjudicator decided it

    def text(self, names: list[str]) -> str:
        frames = f"frame {self.start}" if self.stop - self.start == 1 else f"frames {self.start}–{self.stop - 1} ({self.stop - self.start})"
        said = " · ".join(f"{name} {SAID[v]}" for name, v in zip(names, self.votes))
        outcome = f"decided {self.merged}" if self.decided else ("open" if self.merged == UNDECIDED else f"vote {self.merged}")
        return f"{frames}   {self.reason}   {said}   → {outcome}"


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
    def merged_labels(self) -> np.ndarray:
        if self.result is None:
            return np.full(self.ref.n_frames, UNDECIDED, dtype=np.int8)
        return self.result.labels

    def decided(self) -> np.ndarray:
        if self.result is None:
            return np.zeros(self.ref.n_frames, dtype=bool)
        return np.isin(self.result.source, ("adjudicated", "adjudicators-disagree"))

    def _runs(self) -> list[Disagreement]:
        mask = self.to_adjudicate
        if not mask.any():
            return []
        rows = self.matrix.astype(np.int64) + 1
        key = (rows * (3 ** np.arange(rows.shape[1]))).sum(axis=1) if rows.shape[1] else np.zeros(rows.shape[0], np.int64)
        decided = self.decided()
        key = key * 8 + (self.result.labels.astype(np.int64) + 1) * 2 + decided
        key = np.where(mask, key, -1)
        edges = np.flatnonzero(np.diff(key)) + 1
        starts = np.concatenate(([0], edges))
        stops = np.concatenate((edges, [key.size]))
        out = []
        for start, stop in zip(starts, stops):
            if not mask[start]:
                continue
            out.append(Disagreement(
                int(start), int(stop), tuple(int(v) for v in self.matrix[start]), str(self.vote.source[start]),
                int(self.result.labels[start]), bool(decided[start]),
            ))  # fmt: skip
        return out

    def next_open(self, after: int) -> int | None:
        """The first frame after ``after`` (wrapping) still to adjudicate and not decided."""
        todo = np.flatnonzero(self.to_adjudicate & ~self.decided())
        if todo.size == 0:
            return None
        later = todo[todo > after]
        return int(later[0] if later.size else todo[0])


class DisagreementModel(QAbstractTableModel):
    """One row per disagreement: frames, why, what each annotator said, the outcome."""

    def __init__(self, parent=None):
        super().__init__(parent)
        self.names: list[str] = []
        self.items: list[Disagreement] = []

    def set_items(self, names: list[str], items: list[Disagreement]) -> None:
        self.beginResetModel()
        self.names, self.items = list(names), list(items)
        self.endResetModel()

    def rowCount(self, parent=QModelIndex()) -> int:
        return 0 if parent.isValid() else len(self.items)

    def columnCount(self, parent=QModelIndex()) -> int:
        return 0 if parent.isValid() else 3 + len(self.names)

    def headerData(self, section, orientation, role=Qt.ItemDataRole.DisplayRole):
        if role != Qt.ItemDataRole.DisplayRole or orientation != Qt.Orientation.Horizontal:
            return None
        return (["frames", "why"] + self.names + ["result"])[section]

    def data(self, index, role=Qt.ItemDataRole.DisplayRole):
        if not index.isValid():
            return None
        item, col = self.items[index.row()], index.column()
        votes = 2 <= col < 2 + len(self.names)
        if role == Qt.ItemDataRole.DisplayRole:
            if col == 0:
                return str(item.start) if item.stop - item.start == 1 else f"{item.start}–{item.stop - 1}"
            if col == 1:
                return item.reason
            if votes:
                return SAID[item.votes[col - 2]]
            return f"decided {item.merged}" if item.decided else ("open" if item.merged == UNDECIDED else f"vote {item.merged}")
        if role == Qt.ItemDataRole.BackgroundRole and (votes or col == 2 + len(self.names)):
            value = item.votes[col - 2] if votes else item.merged
            colour = np.array(COLOURS[value] if value != UNDECIDED or votes else UNDECIDED_COLOUR)
            return QColor(*(0.45 * colour + 0.55 * 255).astype(int))  # a tint: the text stays readable
        if role == Qt.ItemDataRole.TextAlignmentRole and col >= 2:
            return Qt.AlignmentFlag.AlignCenter
        if role == Qt.ItemDataRole.ToolTipRole:
            return item.text(self.names) + "\nclick to select these frames, then press 1 or 0 to decide them"
        return None


class ReviewPanel(QWidget):
    """The list of disagreements, a summary line and the button that saves the merge."""

    run_activated = Signal(int, int)  # start, stop of the run to select
    save_requested = Signal()

    def __init__(self, parent=None):
        super().__init__(parent)
        self.summary = QLabel("")
        self.summary.setWordWrap(True)
        self.only_open = QCheckBox("only open ones")
        self.only_open.setChecked(False)
        self.only_open.toggled.connect(lambda _: self._refill())
        self.model = DisagreementModel(self)
        self.view = QTableView()
        self.view.setModel(self.model)
        self.view.setSelectionBehavior(QAbstractItemView.SelectionBehavior.SelectRows)
        self.view.setSelectionMode(QAbstractItemView.SelectionMode.SingleSelection)
        self.view.setEditTriggers(QAbstractItemView.EditTrigger.NoEditTriggers)
        self.view.verticalHeader().hide()
        self.view.verticalHeader().setDefaultSectionSize(22)
        self.view.horizontalHeader().setSectionResizeMode(QHeaderView.ResizeMode.ResizeToContents)
        self.view.horizontalHeader().setStretchLastSection(True)
        self.view.setShowGrid(False)
        self.view.clicked.connect(self._clicked)
        self.view.activated.connect(self._clicked)
        self.save = QPushButton("Save merged labels")
        self.save.setToolTip("write merged.csv and merged.json (what training reads) for this recording")
        self.save.clicked.connect(self.save_requested)
        top = QHBoxLayout()
        top.addWidget(QLabel("<b>Disagreements to adjudicate</b>"))
        top.addStretch(1)
        top.addWidget(self.only_open)
        layout = QVBoxLayout(self)
        layout.setContentsMargins(0, 0, 0, 0)
        layout.addLayout(top)
        layout.addWidget(self.summary)
        layout.addWidget(self.view, 1)
        layout.addWidget(self.save)
        self._data: ReviewData | None = None

    def show_data(self, data: ReviewData) -> None:
        self._data = data
        self._refill()

    def _refill(self) -> None:
        data = self._data
        if data is None or data.vote is None:
            self.model.set_items([], [])
            self.summary.setText("nobody has labelled this recording yet")
            return
        items = data.disagreements
        open_ = [d for d in items if not d.decided]
        frames = sum(d.stop - d.start for d in items)
        counts = data.result.counts()
        self.summary.setText(
            f"{len(items)} runs ({frames} frames), {len(open_)} still open · merged: "
            f"{counts['good']} good, {counts['bad']} unacceptable, {counts['undecided']} undecided "
            f"· annotators: {', '.join(data.names)}"
        )
        self.model.set_items(data.names, open_ if self.only_open.isChecked() else items)

    def _clicked(self, index) -> None:
        if index.isValid():
            item = self.model.items[index.row()]
            self.run_activated.emit(item.start, item.stop)
