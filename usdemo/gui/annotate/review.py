"""Review mode of the Annotate tab: the table of disagreements over :class:`~usdemo.annotate.review.ReviewData`.

Above the table, the agreement between the annotators (the figures of ``usdemo labels
report``, from the same core code, each with its plain meaning; the precise term in the
tooltip). Rows say in plain words why a run needs a look ("votes split evenly"); frames
are numbered from 1, as people count. The panel's width is the user's: nothing in it
asks for more room when its text changes.
"""

from __future__ import annotations

import numpy as np
import concurrent.futures

from PySide6.QtCore import QAbstractTableModel, QModelIndex, QObject, Qt, Signal
from PySide6.QtGui import QColor
from PySide6.QtWidgets import (
    QAbstractItemView, QCheckBox, QHBoxLayout, QHeaderView, QLabel, QPushButton, QSizePolicy, QTableView, QVBoxLayout, QWidget,
)  # fmt: skip

from usdemo.annotate import UNDECIDED
from usdemo.annotate.agreement import TERMS, agreement_report, summary_lines
from usdemo.annotate.review import PLAIN_SOURCE, SAID, Disagreement, ReviewData
from usdemo.gui.annotate.timeline import COLOURS, UNDECIDED_COLOUR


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
            if col == 0:  # 1-based, as people count frames
                return str(item.start + 1) if item.stop - item.start == 1 else f"{item.start + 1}–{item.stop}"
            if col == 1:
                return PLAIN_SOURCE.get(item.reason, item.reason)
            if votes:
                return SAID[item.votes[col - 2]]
            return item.outcome if item.decided else ("open" if item.merged == UNDECIDED else f"vote: {item.merged}")
        if role == Qt.ItemDataRole.BackgroundRole and (votes or col == 2 + len(self.names)):
            value = item.votes[col - 2] if votes else item.merged
            colour = np.array(COLOURS[value] if value != UNDECIDED or votes else UNDECIDED_COLOUR)
            return QColor(*(0.45 * colour + 0.55 * 255).astype(int))  # a tint: the text stays readable
        if role == Qt.ItemDataRole.TextAlignmentRole and col >= 2:
            return Qt.AlignmentFlag.AlignCenter
        if role == Qt.ItemDataRole.ToolTipRole:
            said = " · ".join(f"{name} {SAID[v]}" for name, v in zip(self.names, item.votes))
            return (f"merge outcome: {item.reason} ({PLAIN_SOURCE.get(item.reason, item.reason)})\nvotes: {said}\n"
                    f"frames {item.start}–{item.stop - 1} counted from 0, as in the files\n"
                    "click to select these frames, then press 1 or 0 to decide them")
        return None


class _AgreementBridge(QObject):
    """Carries an agreement report computed in a worker thread into the GUI thread (queued)."""

    ready = Signal(object, object)  # (key, report or None)


class ReviewPanel(QWidget):
    """The list of disagreements, a summary line and the button that saves the merge."""

    run_activated = Signal(int, int)  # start, stop of the run to select
    save_requested = Signal()

    def __init__(self, parent=None):
        super().__init__(parent)
        self.summary = QLabel("")
        self.summary.setWordWrap(True)
        self.agreement = QLabel("")
        self.agreement.setWordWrap(True)
        self.agreement.setTextFormat(Qt.TextFormat.RichText)
        self.agreement.setToolTip("; ".join(TERMS.values()) + ": the figures of `usdemo labels report` for this recording")
        for label in (self.summary, self.agreement):
            # Wrapped text of any length fits the width it is given rather than asking for more.
            label.setSizePolicy(QSizePolicy.Policy.Ignored, QSizePolicy.Policy.Preferred)
        self.setMinimumWidth(320)
        self.only_open = QCheckBox("only open ones")
        self.only_open.setToolTip("hide the rows decided by the adjudicator or settled by the vote")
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
        # Interactive, not ResizeToContents: columns sized to their text would re-size the
        # panel whenever the rows change (a row picked, a run decided).
        self.view.horizontalHeader().setSectionResizeMode(QHeaderView.ResizeMode.Interactive)
        self.view.horizontalHeader().setDefaultSectionSize(70)
        self.view.setSizePolicy(QSizePolicy.Policy.Ignored, QSizePolicy.Policy.Expanding)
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
        layout.addWidget(self.agreement)
        layout.addWidget(self.view, 1)
        layout.addWidget(self.save)
        self._data: ReviewData | None = None
        self._sized_for: int | None = None  # the frame count the columns were sized for
        # The statistics (and loading statsmodels the first time) take longer than a key
        # press may: they are computed in a worker and shown when ready.
        self._agreement_key: tuple | None = None
        self._pool = concurrent.futures.ThreadPoolExecutor(max_workers=1, thread_name_prefix="agreement")
        self._bridge = _AgreementBridge(self)
        self._bridge.ready.connect(self._agreement_ready)
        self.destroyed.connect(lambda *_: self._pool.shutdown(wait=False, cancel_futures=True))

    def show_data(self, data: ReviewData) -> None:
        self._data = data
        self._refill()

    def _refill(self) -> None:
        data = self._data
        if data is None or data.vote is None:
            self.model.set_items([], [])
            self.summary.setText("nobody has labelled this recording yet")
            self.agreement.setText("")
            return
        items = data.disagreements
        open_ = data.open_runs
        frames = sum(d.stop - d.start for d in items)
        settled = sum(1 for d in items if not d.decided and d.merged != UNDECIDED)
        counts = data.result.counts()
        self.summary.setText(
            f"{len(items)} runs ({frames} frames) to look at: {len(open_)} waiting for a decision, "
            f"{settled} settled by the vote, {len(items) - len(open_) - settled} decided · merged: "
            f"{counts['good']} good, {counts['bad']} unacceptable, {counts['undecided']} undecided "
            f"· annotators: {', '.join(data.names)}"
        )
        self._ask_agreement(data)
        new_names = self.model.names != list(data.names) or self._sized_for != data.ref.n_frames
        self.model.set_items(data.names, open_ if self.only_open.isChecked() else items)
        if new_names:
            self._size_columns(len(data.names), data.ref.n_frames)

    def _size_columns(self, n_names: int, n_frames: int) -> None:
        # Set once per set of annotators and recording, never from the rows' text: the panel keeps its width.
        # The frames column fits the widest range this recording can have ("1610–1699"), never "161-1...".
        self._sized_for = n_frames
        metrics = self.view.fontMetrics()
        frames = metrics.horizontalAdvance(f"{n_frames}–{n_frames}") + 16
        header = self.view.horizontalHeader()
        for col, width in enumerate([max(56, frames), 118] + [56] * n_names):
            header.resizeSection(col, width)

    def _ask_agreement(self, data: ReviewData) -> None:
        key = (tuple(data.names), data.matrix.tobytes())
        if key == self._agreement_key:
            return
        self._agreement_key = key
        if len(data.names) < 2:
            self.agreement.setText(agreement_html(None))
            return
        self.agreement.setText("<b>Agreement</b>: computing…")
        matrix, names, emit = data.matrix.copy(), list(data.names), self._bridge.ready.emit

        def work():
            try:
                emit(key, agreement_report(matrix, names, pairs=False))
            except Exception as exc:  # shown, not raised in a thread nobody joins
                emit(key, exc)

        self._pool.submit(work)

    def _agreement_ready(self, key, report) -> None:
        if key != self._agreement_key:
            return  # the labels changed meanwhile: a newer report is on its way
        if isinstance(report, Exception):
            self.agreement.setText(f"<b>Agreement</b>: could not be computed ({report})")
        else:
            self.agreement.setText(agreement_html(report))

    def _clicked(self, index) -> None:
        if index.isValid():
            item = self.model.items[index.row()]
            self.run_activated.emit(item.start, item.stop)


def agreement_html(report: dict | None) -> str:
    """The agreement figures with their plain meaning, as the panel shows them."""
    if report is None:
        return "<i>agreement: needs labels from at least two annotators</i>"
    rows = "".join(
        f"<tr><td><b>{term}</b></td><td align='right'>&nbsp;{'n/a' if value is None else f'{value:.2f}'}&nbsp;</td>"
        f"<td>{meaning}</td></tr>"
        for term, value, meaning in summary_lines(report)
    )
    return f"<b>Agreement</b> over {report['n_frames_pairable']} frames labelled by two or more:<table>{rows}</table>"
