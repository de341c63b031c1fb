"""One run opened: its curves, confusion matrix, per-subject table and ROC curve."""

from __future__ import annotations

import math

import pyqtgraph as pg
from PySide6.QtCore import Qt
from PySide6.QtWidgets import QGridLayout, QLabel, QSizePolicy, QTableWidget, QTableWidgetItem, QVBoxLayout, QWidget

from usdemo.gui.model.curves import CurvesView
from usdemo.model.runs import RunSummary


def _cell(v) -> str:
    if isinstance(v, float):
        return "-" if not math.isfinite(v) else f"{v:.3f}"
    return "-" if v is None else str(v)


def fill_table(table: QTableWidget, header: list[str], rows: list[list]) -> None:
    table.clear()
    table.setColumnCount(len(header))
    table.setHorizontalHeaderLabels(header)
    table.setRowCount(len(rows))
    for r, row in enumerate(rows):
        for c, v in enumerate(row):
            table.setItem(r, c, QTableWidgetItem(_cell(v)))
    table.resizeColumnsToContents()


MAX_ROWS_SHOWN = 8  # a table taller than this scrolls


def _fit_rows(table: QTableWidget) -> None:
    """Make ``table`` exactly as tall as its header and rows (up to MAX_ROWS_SHOWN): no row hidden behind a
    scroll bar in a table that has room for it."""
    rows = min(table.rowCount(), MAX_ROWS_SHOWN)
    height = table.horizontalHeader().sizeHint().height() + 2 * table.frameWidth()
    height += sum(table.rowHeight(r) for r in range(rows)) if rows else table.verticalHeader().defaultSectionSize()
    height += table.horizontalScrollBar().sizeHint().height()  # room for it, shown or not: the rows stay whole
    table.setFixedHeight(height)


class RunDetail(QWidget):
    def __init__(self, parent=None):
        super().__init__(parent)
        self.title = QLabel()
        self.curves = CurvesView()
        self.confusion = QTableWidget(2, 2)
        self.confusion.setFixedHeight(96)
        self.per_subject = QTableWidget()
        self.per_subject.setSizePolicy(QSizePolicy.Preferred, QSizePolicy.Fixed)  # as tall as its rows (_fit_rows)
        self.roc = pg.PlotWidget(title="ROC curve")
        self.roc.setBackground("w")
        self.roc.setLabel("bottom", "false positive rate")
        self.roc.setLabel("left", "true positive rate")
        self.roc.setXRange(0, 1)
        self.roc.setYRange(0, 1)
        self.roc.setMinimumHeight(160)
        self.roc.plot([0, 1], [0, 1], pen=pg.mkPen("#bbb", style=Qt.DashLine))
        self.roc_curve = self.roc.plot([], [], pen=pg.mkPen("#9467bd", width=2))
        self.roc_note = QLabel()
        self.roc_note.setWordWrap(True)
        self.source = QLabel()
        self.source.setWordWrap(True)
        self.sensitivity = QLabel()
        self.sensitivity.setWordWrap(True)
        side = QVBoxLayout()
        for w in (self.source, self.sensitivity, self.confusion, self.per_subject):
            side.addWidget(w)
        side.addWidget(self.roc, 1)
        side.addWidget(self.roc_note)
        grid = QGridLayout(self)
        grid.addWidget(self.title, 0, 0, 1, 2)
        grid.addWidget(self.curves, 1, 0)
        grid.addLayout(side, 1, 1)
        grid.setColumnStretch(0, 3)
        grid.setColumnStretch(1, 2)

    def show_run(self, run: RunSummary, evaluation: dict | None = None, status: str | None = None) -> None:
        """``status``: the run's status line as read off the GUI thread (None: looked up here, in its folder)."""
        s = run.settings()
        self.title.setText(f"<b>{run.name}</b>: {s['variant']} on {s['backbone']} {s['image size']} px, "
                           f"validation {s['validation']} — {status if status is not None else run.status()}")
        self.curves.set_history(run.history, run.name)
        figure = run.sensitivity()
        line = figure["line"][:1].upper() + figure["line"][1:]
        self.sensitivity.setText(line)
        self.sensitivity.setStyleSheet("color:#b00020;" if figure["flat"] else "")
        report = evaluation or run.report
        if evaluation:
            self.source.setText(f"Evaluated on {', '.join(evaluation.get('evaluated', []))}"
                                + (" (includes subjects the model was trained on: optimistic)" if evaluation.get("leaky") else ""))
        elif run.report:
            self.source.setText(f"The best model on the validation subject(s) {s['validation']}")
        else:
            self.source.setText("No report yet: the run has not finished")
        self.show_report(report or {})

    def show_report(self, report: dict) -> None:
        conf = report.get("confusion") or [[0, 0], [0, 0]]
        fill_table(self.confusion, ["predicted bad", "predicted good"], conf)
        self.confusion.setVerticalHeaderLabels(["true bad", "true good"])
        rows = [[name, m.get("n"), m.get("accuracy"), m.get("balanced_accuracy"), m.get("roc_auc"), m.get("f1")]
                for name, m in (report.get("per_subject") or {}).items()]
        rows.append(["all", report.get("n"), report.get("accuracy"), report.get("balanced_accuracy"),
                     report.get("roc_auc"), report.get("f1")])
        fill_table(self.per_subject, ["subject", "frames", "accuracy", "balanced acc.", "ROC-AUC", "F1"],
                   rows if report else [])
        _fit_rows(self.per_subject)
        roc = report.get("roc") or {}
        self.roc_curve.setData(roc.get("fpr", []), roc.get("tpr", []))
        auc = report.get("roc_auc")
        if roc.get("fpr"):
            self.roc_note.setText(f"ROC-AUC {_cell(auc)} on {report.get('n')} frames")
        else:
            self.roc_note.setText("The ROC curve is drawn from an evaluation: choose recordings and press Evaluate")
