"""The Runs view: the study's runs as a table; open one, evaluate it, compare two.

The runs, their newest evaluations and the recordings are read off the GUI thread
(usdemo.gui.study_reader, :func:`read_runs`) and shown when read.
"""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path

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
    QStackedWidget,
    QTableWidget,
    QTabWidget,
    QVBoxLayout,
    QWidget,
)

from usdemo.gui.model.run_detail import RunDetail, fill_table
from usdemo.gui.study_reader import ReadsTheStudy, StudyReader
from usdemo.gui.worker import JobWorker
from usdemo.model import runs as core

COLUMNS = ["run", "model", "backbone", "size", "epochs", "lr", "batch", "validation", "val acc.", "val bal. acc.",
           "val ROC-AUC", "P/F ratio", "test", "test acc.", "test bal. acc.", "status"]
READING = "reading the study…"
RATIO_HELP = ("Pose/force sensitivity over the logit's spread across frames (usdemo.model.sensitivity): how much Q "
              "changes when only the pose and force move within the guidance bound. Near zero (\"flat\") the model "
              "cannot rank moves and guidance refuses it; \"-\": the run predates the figure")


def ratio_cell(figure: dict) -> str:
    """The P/F ratio column: the ratio, marked flat where guidance refuses the run; "-" when unknown."""
    ratio = figure.get("ratio")
    if not isinstance(ratio, (int, float)) or ratio != ratio:
        return "-"
    return f"{ratio:.3g} flat" if figure.get("flat") else f"{ratio:.3g}"


@dataclasses.dataclass
class RunsRead:
    """What the Runs view shows, read from the study's folder (off the GUI thread)."""

    runs: list[core.RunSummary]
    rows: list[list]  # the table's rows, one per run (COLUMNS)
    figures: list[dict]  # each run's pose/force sensitivity (RunSummary.sensitivity)
    statuses: dict[str, str]  # run name -> its status line
    evaluations: dict[str, dict | None]  # run name -> its newest evaluation (evaluations/eval-*.json), None: none
    recordings: list[tuple[str, str]]  # (path, subject) of the labelled recordings one can evaluate on


def _newest_evaluation(run: core.RunSummary) -> dict | None:
    evals = run.evaluations()
    if not evals:
        return None
    try:
        return json.loads(evals[-1].read_text())
    except (OSError, ValueError):  # being written, or damaged: the run's own report is shown instead
        return None


def read_runs(study) -> RunsRead:
    """Everything the Runs view shows of ``study``: its files are read here, never in the GUI thread."""
    runs = core.list_runs(study.runs_dir)
    rows, figures, statuses, evaluations = [], [], {}, {}
    for r in runs:
        s, b, t, f = r.settings(), r.best(), r.test(), r.sensitivity()
        status = statuses[r.name] = r.status()
        rows.append([r.name, s["variant"], s["backbone"], s["image size"], f"{s['warm epochs']}+{s['epochs']}",
                     s["lr"], s["batch"], s["validation"], b["accuracy"], b["balanced_accuracy"], b["roc_auc"],
                     ratio_cell(f), s["test"], t["accuracy"], t["balanced_accuracy"], status])
        figures.append(f)
        evaluations[r.name] = _newest_evaluation(r)
    recordings = [(str(s.path), s.subject) for s in core.recording_statuses(study) if s.usable]
    return RunsRead(runs, rows, figures, statuses, evaluations, recordings)


class RunsView(ReadsTheStudy, QWidget):
    message = Signal(str, str)
    evaluated = Signal(dict)

    def __init__(self, study, parent=None):
        super().__init__(parent)
        self.study = study
        self.runs: list[core.RunSummary] = []
        self.run_statuses: dict[str, str] = {}  # run name -> status line, as read
        self.latest_evaluations: dict[str, dict | None] = {}  # run name -> newest evaluation, as read
        self.shown_root: Path | None = None  # the study whose runs are shown; None before the first read
        self.worker: JobWorker | None = None
        self.reader = StudyReader(self, lambda: self.study, read_runs, self._show_read, self._read_failed,
                                  "runs reading")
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
        self.read_note = QLabel()  # "reading the study…" during a re-read, or why the last read failed
        self.read_note.setStyleSheet("color:#666;")
        self.reading_label = QLabel(READING)  # instead of the views' content while the first read runs
        self.reading_label.setAlignment(Qt.AlignCenter)
        self.reading_label.setWordWrap(True)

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
        head.addWidget(self.read_note)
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
        self.content = split
        self.pages = QStackedWidget()
        self.pages.addWidget(self.reading_label)
        self.pages.addWidget(self.content)
        layout = QVBoxLayout(self)
        layout.addWidget(self.pages)
        self.refresh()

    # -- the study (read off the GUI thread) --------------------------------------------------------
    def refresh(self) -> None:
        """Re-read the runs and the recordings off the GUI thread; they are shown when read, the run open and the
        two compared staying chosen. Until the study's first read is in, the view says it is reading."""
        if not self.study_shown:
            self._clear()
        self.reader.request()
        self._say_reading()

    def _say_reading(self) -> None:
        if self.study_shown:
            self.read_note.setText(READING if self.reading else "")
        else:
            self.reading_label.setText(READING)
            self.pages.setCurrentWidget(self.reading_label)

    def _clear(self) -> None:
        """Nothing of another study stays on screen (or selectable) while this one is read."""
        self.shown_root = None
        self.runs, self.run_statuses, self.latest_evaluations = [], {}, {}
        self.table.blockSignals(True)
        fill_table(self.table, COLUMNS, [])
        self.table.blockSignals(False)
        for box in (self.compare_a, self.compare_b):
            box.blockSignals(True)
            box.clear()
            box.blockSignals(False)
        self._compare()
        self.recordings.clear()

    def _read_failed(self, text: str) -> None:
        line = f"could not read the study: {text}"
        if self.study_shown:
            self.read_note.setText(line)
        else:
            self.reading_label.setText(line)
        self.message.emit("error", line)

    def _show_read(self, read: RunsRead) -> None:
        """Show what :func:`read_runs` read (in the GUI thread); the run open and the two compared stay chosen."""
        chosen = self.selected()
        keep = chosen.name if chosen is not None else None
        pair = [box.currentText() for box in (self.compare_a, self.compare_b)]
        self.runs, self.run_statuses, self.latest_evaluations = read.runs, read.statuses, read.evaluations
        self.shown_root = Path(self.study.root)
        self.pages.setCurrentWidget(self.content)
        self._say_reading()
        rows, figures = read.rows, read.figures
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
        for path, subject in read.recordings:
            item = QListWidgetItem(f"{Path(path).name} ({subject})")
            item.setData(Qt.UserRole, path)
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
        self.detail.show_run(run, self.latest_evaluations.get(run.name), self.run_statuses.get(run.name))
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
        self.latest_evaluations[run.name] = report  # as the next read will find it
        self.detail.show_run(run, report, self.run_statuses.get(run.name))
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

    def closeEvent(self, event) -> None:
        self.reader.close()  # a read still running is not shown in a closed view
        super().closeEvent(event)

    def shutdown(self) -> bool:
        self.reader.close()
        if self.worker is not None:
            self.worker.close()
        return True
