"""The Runs view: the study's runs as a table; open one, evaluate it, compare two."""

from __future__ import annotations

import json

from PySide6.QtCore import Qt, Signal
from PySide6.QtGui import QColor
from PySide6.QtWidgets import (
    QAbstractItemView,
    QComboBox,
    QHBoxLayout,
    QHeaderView,
    QLabel,
    QListWidget,
    QListWidgetItem,
    QPushButton,
    QSplitter,
    QTableWidget,
    QTabWidget,
    QVBoxLayout,
    QWidget,
)

from usdemo.gui.model.run_detail import RunDetail, fill_table
from usdemo.gui.worker import JobWorker
from usdemo.model import runs as core

COLUMNS = ["run", "model", "backbone", "size", "epochs", "lr", "batch", "validation", "val acc.", "val bal. acc.",
           "val ROC-AUC", "P/F ratio", "test", "test acc.", "test bal. acc.", "status"]
RATIO_HELP = ("Pose/force sensitivity over the logit's spread across frames (usdemo.model.sensitivity): how much Q "
              "changes when only the pose and force move within the guidance bound. Near zero (\"flat\") the model "
              "cannot rank moves and guidance refuses it; \"-\": the run predates the figure")


def ratio_cell(figure: dict) -> str:
    """The P/F ratio column: the ratio, marked flat where guidance refuses the run; "-" when unknown."""
    ratio = figure.get("ratio")
    if not isinstance(ratio, (int, float)) or ratio != ratio:
        return "-"
    return f"{ratio:.3g} flat" if figure.get("flat") else f"{ratio:.3g}"


class RunsView(QWidget):
    message = Signal(str, str)
    evaluated = Signal(dict)

    def __init__(self, study, parent=None):
        super().__init__(parent)
        self.study = study
        self.runs: list[core.RunSummary] = []
        self.worker: JobWorker | None = None
        self.table = QTableWidget()
        self.table.setSelectionBehavior(QAbstractItemView.SelectRows)
        self.table.setSelectionMode(QAbstractItemView.SingleSelection)
        self.table.setEditTriggers(QAbstractItemView.NoEditTriggers)
        self.table.itemSelectionChanged.connect(self._open_selected)
        self.detail = RunDetail()
        self.recordings = QListWidget()
        self.recordings.setToolTip("Labelled recordings to evaluate the selected run on")
        self.eval_button = QPushButton("Evaluate")
        self.eval_button.clicked.connect(self.evaluate)
        self.eval_status = QLabel()
        self.eval_status.setWordWrap(True)
        self.compare_a, self.compare_b = QComboBox(), QComboBox()
        self.compare_a.currentIndexChanged.connect(self._compare)
        self.compare_b.currentIndexChanged.connect(self._compare)
        self.compare_table = QTableWidget()
        refresh = QPushButton("Refresh")
        refresh.clicked.connect(self.refresh)

        evaluate = QWidget()
        ev = QVBoxLayout(evaluate)
        ev.addWidget(QLabel("Evaluate the selected run on:"))
        ev.addWidget(self.recordings, 1)
        ev.addWidget(self.eval_button)
        ev.addWidget(self.eval_status)
        compare = QWidget()
        cv = QVBoxLayout(compare)
        pick = QHBoxLayout()
        pick.addWidget(QLabel("A"))
        pick.addWidget(self.compare_a, 1)
        pick.addWidget(QLabel("B"))
        pick.addWidget(self.compare_b, 1)
        cv.addLayout(pick)
        cv.addWidget(self.compare_table, 1)
        side = self.side = QTabWidget()
        side.addTab(evaluate, "Evaluate")
        side.addTab(compare, "Compare two runs")
        top = QWidget()
        tv = QVBoxLayout(top)
        head = QHBoxLayout()
        head.addWidget(QLabel("<b>Runs of this study</b> (the runs folder); select one to open it"))
        head.addStretch(1)
        head.addWidget(refresh)
        tv.addLayout(head)
        tv.addWidget(self.table)
        bottom = QSplitter()
        bottom.addWidget(self.detail)
        bottom.addWidget(side)
        bottom.setSizes([900, 380])
        split = QSplitter(Qt.Vertical)
        split.addWidget(top)
        split.addWidget(bottom)
        split.setSizes([220, 580])
        layout = QVBoxLayout(self)
        layout.addWidget(split)
        self.refresh()

    def set_study(self, study) -> None:
        self.study = study
        self.refresh()

    def refresh(self) -> None:
        """Re-read the runs and the recordings; the run open and the two compared stay chosen."""
        chosen = self.selected()
        keep = chosen.name if chosen is not None else None
        pair = [box.currentText() for box in (self.compare_a, self.compare_b)]
        self.runs = core.list_runs(self.study.runs_dir)
        rows, figures = [], []
        for r in self.runs:
            s, b, t, f = r.settings(), r.best(), r.test(), r.sensitivity()
            rows.append([r.name, s["variant"], s["backbone"], s["image size"], f"{s['warm epochs']}+{s['epochs']}",
                         s["lr"], s["batch"], s["validation"], b["accuracy"], b["balanced_accuracy"], b["roc_auc"],
                         ratio_cell(f), s["test"], t["accuracy"], t["balanced_accuracy"], r.status()])
            figures.append(f)
        self.table.blockSignals(True)
        fill_table(self.table, COLUMNS, rows)
        column = COLUMNS.index("P/F ratio")
        self.table.horizontalHeaderItem(column).setToolTip(RATIO_HELP)
        for row, f in enumerate(figures):
            item = self.table.item(row, column)
            item.setToolTip(f["line"])
            if f["flat"]:
                item.setForeground(QColor("#b00020"))
        self.table.blockSignals(False)
        names = [r.name for r in self.runs]
        for box, default, name in ((self.compare_a, 1, pair[0]), (self.compare_b, 0, pair[1])):
            box.blockSignals(True)
            box.clear()
            box.addItems(names)
            box.setCurrentIndex(names.index(name) if name in names else min(default, len(names) - 1))
            box.blockSignals(False)
        self._compare()
        self.recordings.clear()
        for s in core.recording_statuses(self.study):
            if s.usable:
                item = QListWidgetItem(f"{s.path.name} ({s.subject})")
                item.setData(Qt.UserRole, str(s.path))
                item.setFlags(item.flags() | Qt.ItemIsUserCheckable)
                item.setCheckState(Qt.Unchecked)
                self.recordings.addItem(item)
        if self.runs:
            self.table.selectRow(names.index(keep) if keep in names else 0)

    def selected(self) -> core.RunSummary | None:
        rows = self.table.selectionModel().selectedRows()
        return self.runs[rows[0].row()] if rows else None

    def _open_selected(self) -> None:
        run = self.selected()
        if run is None:
            return
        evals = run.evaluations()
        latest = json.loads(evals[-1].read_text()) if evals else None
        self.detail.show_run(run, latest)
        val = set(run.split.get("val_subjects", []))
        for i in range(self.recordings.count()):
            item = self.recordings.item(i)
            subject = item.text().rsplit("(", 1)[-1].rstrip(")")
            item.setCheckState(Qt.Checked if subject in val else Qt.Unchecked)

    def checked_recordings(self) -> list[str]:
        items = (self.recordings.item(i) for i in range(self.recordings.count()))
        return [it.data(Qt.UserRole) for it in items if it.checkState() == Qt.Checked]

    def evaluate(self) -> None:
        run = self.selected()
        chosen = self.checked_recordings()
        if run is None:
            self.eval_status.setText("Select a run in the table first")
            return
        if not chosen:
            self.eval_status.setText("Tick at least one recording to evaluate on")
            return
        self.eval_button.setEnabled(False)
        self.eval_status.setText(f"evaluating {run.name} on {len(chosen)} recording(s)…")
        self.worker = JobWorker(lambda stop: core.evaluation_job(run.path, chosen, stop=stop), "evaluation", self)
        self.worker.finished.connect(lambda report, run=run: self._evaluated(run, report))
        self.worker.failed.connect(self._eval_failed)
        self.worker.start()

    def _evaluated(self, run, report) -> None:
        self.worker = None
        self.eval_button.setEnabled(True)
        if report is None:
            self.eval_status.setText("evaluation stopped")
            return
        self.eval_status.setText(f"accuracy {report['accuracy']:.3f}, balanced {report['balanced_accuracy']:.3f} "
                                 f"on {report['n']} frames; kept in {run.name}/evaluations")
        self.detail.show_run(run, report)
        self.evaluated.emit(report)

    def _eval_failed(self, text: str) -> None:
        self.worker = None
        self.eval_button.setEnabled(True)
        self.eval_status.setText(text)
        self.message.emit("error", text)

    def _compare(self) -> None:
        a, b = self.compare_a.currentIndex(), self.compare_b.currentIndex()
        if a < 0 or b < 0 or not self.runs:
            fill_table(self.compare_table, ["", "A", "B", "B - A"], [])
            return
        # Short headers (the runs' names are in the boxes above and the tooltips): the four columns fit the
        # side panel, the first one giving way (its long setting names elided) before B goes off-screen.
        fill_table(self.compare_table, ["", "A", "B", "B - A"],
                   [list(r) for r in core.compare_runs(self.runs[a], self.runs[b])])
        for column, name in ((1, self.runs[a].name), (2, self.runs[b].name)):
            self.compare_table.horizontalHeaderItem(column).setToolTip(name)
        header = self.compare_table.horizontalHeader()
        header.setSectionResizeMode(0, QHeaderView.Stretch)
        for column in (1, 2, 3):
            header.setSectionResizeMode(column, QHeaderView.ResizeToContents)
        for row in range(self.compare_table.rowCount()):
            for column in range(4):
                item = self.compare_table.item(row, column)
                if item is not None:
                    item.setToolTip(item.text())

    def shutdown(self) -> bool:
        if self.worker is not None:
            self.worker.close()
        return True
