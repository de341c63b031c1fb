"""The Ablation view: Net1-Net4 (and the image-only start) trained several times; launch, watch, table and chart."""

from __future__ import annotations

from PySide6.QtCore import Qt, Signal
from PySide6.QtGui import QPixmap
from PySide6.QtWidgets import (
    QComboBox,
    QHBoxLayout,
    QLabel,
    QListWidget,
    QProgressBar,
    QPushButton,
    QSpinBox,
    QTableWidget,
    QVBoxLayout,
    QWidget,
)

from usdemo.errors import UsdemoError
from usdemo.gui.model.run_detail import fill_table
from usdemo.gui.worker import JobWorker
from usdemo.model import runs as core
from usdemo.model.ablation import METRICS, MODEL_TITLES, ablate, make_folds
from usdemo.model.network import VARIANTS


class AblationView(QWidget):
    message = Signal(str, str)
    running_changed = Signal(bool)  # an ablation started (True) or ended: one training at a time

    def __init__(self, study, train_view, parent=None):
        super().__init__(parent)
        self.study, self.train_view = study, train_view
        self.worker: JobWorker | None = None
        self.ablations: list[core.AblationSummary] = []
        self.blocked = ""  # why Launch waits (a training runs in the Train view), "" when it may start
        self.out = None
        self.runs = QSpinBox()
        self.runs.setRange(2, 50)
        self.runs.setValue(5)
        self.runs.setToolTip("k-fold by subject: each fold's subjects are tested once, other subjects choose the "
                             "checkpoint; every model is trained once per fold (the paper trains each net 5 times)")
        self.launch = QPushButton("Launch ablation")
        self.launch.setToolTip("Uses the backbone, size, epochs, lr and batch chosen in the Train view")
        self.launch.clicked.connect(self.start)
        self.stop_button = QPushButton("Stop")
        self.stop_button.setEnabled(False)
        self.stop_button.clicked.connect(lambda: self.worker and self.worker.stop())
        self.progress = QProgressBar()
        self.status = QLabel()
        self.status.setWordWrap(True)
        self.log = QListWidget()
        self.log.setMaximumHeight(120)
        self.choose = QComboBox()
        self.choose.currentIndexChanged.connect(self._show)
        self.table = QTableWidget()
        self.chart = QLabel()
        self.chart.setAlignment(Qt.AlignCenter)
        self.chart.setMinimumHeight(260)
        row = QHBoxLayout()
        row.addWidget(QLabel("Folds"))
        row.addWidget(self.runs)
        row.addWidget(self.launch)
        row.addWidget(self.stop_button)
        row.addStretch(1)
        layout = QVBoxLayout(self)
        layout.addLayout(row)
        layout.addWidget(self.progress)
        layout.addWidget(self.status)
        layout.addWidget(self.log)
        pick = QHBoxLayout()
        pick.addWidget(QLabel("<b>Ablation</b>"))
        pick.addWidget(self.choose, 1)
        layout.addLayout(pick)
        layout.addWidget(self.table)
        layout.addWidget(self.chart, 1)
        self.refresh()

    def set_study(self, study) -> None:
        self.study = study
        self.refresh()

    def refresh(self) -> None:
        self.ablations = core.list_ablations(self.study.runs_dir)
        self.choose.blockSignals(True)
        self.choose.clear()
        self.choose.addItems([a.path.name for a in self.ablations])
        self.choose.blockSignals(False)
        if not self.ablations:
            self.status.setText("No ablation in this study yet: launch one to compare the models of the paper")
        self._show()

    def _show(self) -> None:
        k = self.choose.currentIndex()
        if k < 0 or k >= len(self.ablations):
            fill_table(self.table, ["model"], [])
            self.chart.clear()
            return
        a = self.ablations[k]
        summary = a.doc.get("summary", {})
        rows = [[MODEL_TITLES.get(m, m)] + [_pm(cells.get(x)) for x in METRICS] for m, cells in summary.items()]
        fill_table(self.table, ["model", *[m.replace("_", " ") for m in METRICS]], rows)
        if a.chart is not None:
            self.chart.setPixmap(QPixmap(str(a.chart)).scaledToHeight(300, Qt.SmoothTransformation))
        else:
            self.chart.setText("The chart is drawn when every run has finished")

    def set_blocked(self, why: str) -> None:
        """``why`` Launch must wait (another training runs), or "" when it may start again."""
        self.blocked = why
        if self.worker is None:
            self.launch.setEnabled(not why)
            self.launch.setToolTip(why or "Uses the backbone, size, epochs, lr and batch chosen in the Train view")
            if why:
                self.status.setText(why)
            elif self.status.text().startswith("a training is running"):
                self.status.setText("")

    def start(self) -> None:
        # Everything is checked before anything is made: a refusal leaves no folder behind.
        try:
            if self.blocked:
                raise UsdemoError(self.blocked)
            statuses = self.train_view.statuses
            data = core.training_data(statuses, "subject")
            subjects = [s.subject for s in statuses if s.usable]
            make_folds(subjects, "kfold", self.runs.value())  # at least 3 subjects (train, validation, test)
            out = core.new_run_dir(self.study.runs_dir, "ablation")
            base = self.train_view.form.config(data, str(out)).replace(variant="net4")
            base.validated()
        except UsdemoError as exc:
            self.status.setText(str(exc))
            self.message.emit("error", str(exc))
            return
        self.out = out
        folds = min(self.runs.value(), len(set(subjects)))
        per_run = len(VARIANTS) + (2 if base.warm_epochs else 0)  # the warm start, then image-only goes on beside Net1-4
        self.total, self.done = folds * per_run, 0
        self.progress.setRange(0, self.total)
        self.progress.setValue(0)
        self.log.clear()
        self.worker = JobWorker(lambda stop: ablate(base, folds=folds, stop=stop), "ablation", self)
        self.worker.progress.connect(self._progress)
        self.worker.finished.connect(self._finished)
        self.worker.failed.connect(self._failed)
        self.worker.start()
        self.launch.setEnabled(False)
        self.stop_button.setEnabled(True)
        self.status.setText(f"training {self.total} models into {out.name}…")
        self.running_changed.emit(True)

    def _progress(self, record) -> None:
        if record.kind == "run":
            self.done += 1
            self.progress.setValue(self.done)
            m = record.result.last_metrics if record.result is not None else {}
            self.log.addItem(f"{record.stage}: val accuracy {m.get('val_accuracy', float('nan')):.3f}")
            self.log.scrollToBottom()
        elif record.kind == "epoch":
            self.status.setText(f"{record.stage}: epoch {record.epoch}/{record.epochs} "
                                f"({self.done} of {self.total} models done)")

    def _finished(self, result) -> None:
        self.worker = None
        self.launch.setEnabled(not self.blocked)
        self.stop_button.setEnabled(False)
        self.status.setText("ablation stopped; finished runs are kept" if result.stopped else "ablation finished")
        self.refresh()
        self.running_changed.emit(False)

    def _failed(self, text: str) -> None:
        self.worker = None
        self.launch.setEnabled(not self.blocked)
        self.stop_button.setEnabled(False)
        self.status.setText(text)
        self.message.emit("error", text)
        _remove_if_empty(self.out)
        self.running_changed.emit(False)

    def shutdown(self) -> bool:
        if self.worker is not None:
            self.worker.close()
        return True


def _remove_if_empty(folder) -> None:
    """An ablation that failed before its first model leaves no empty folder among the runs."""
    try:
        if folder is not None and folder.is_dir() and not any(folder.iterdir()):
            folder.rmdir()
    except OSError:
        pass


def _pm(cell) -> str:
    if not cell or cell.get("mean") is None:
        return "n/a"
    return f"{cell['mean']:.3f} ± {cell['std']:.3f}"
