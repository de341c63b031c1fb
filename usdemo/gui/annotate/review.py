"""Review mode of the Annotate tab: the table of disagreements over :class:`~usdemo.annotate.review.ReviewData`."""

from __future__ import annotations

import numpy as np
from PySide6.QtCore import QAbstractTableModel, QModelIndex, Qt, Signal
from PySide6.QtGui import QColor
from PySide6.QtWidgets import QAbstractItemView, QCheckBox, QHBoxLayout, QHeaderView, QLabel, QPushButton, QTableView, QVBoxLayout, QWidget

from usdemo.annotate import UNDECIDED
from usdemo.annotate.review import SAID, Disagreement, ReviewData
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
