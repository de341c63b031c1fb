"""The Train view: the study's recordings by subject, the choices, Train / Stop / Resume, live curves."""

from __future__ import annotations

from pathlib import Path

from PySide6.QtCore import Qt, Signal
from PySide6.QtGui import QBrush, QColor
from PySide6.QtWidgets import (
    QHBoxLayout,
    QLabel,
    QProgressBar,
    QPushButton,
    QSplitter,
    QTreeWidget,
    QTreeWidgetItem,
    QVBoxLayout,
    QWidget,
)

from usdemo.errors import UsdemoError
from usdemo.gui.model.curves import CurvesView
from usdemo.gui.model.train_form import TrainForm
from usdemo.gui.worker import JobWorker
from usdemo.model import runs as core


class TrainView(QWidget):
    message = Signal(str, str)
    run_finished = Signal(str)  # the run folder, when a training ends (finished or stopped)
    running_changed = Signal(bool)  # a training started (True) or ended: one training at a time

    def __init__(self, study, parent=None):
        super().__init__(parent)
        self.study = study
        self.worker: JobWorker | None = None
        self.clock: core.TrainingClock | None = None
        self.statuses: list[core.RecordingStatus] = []
        self.current_out: Path | None = None
        self.resumable: Path | None = None  # a stopped run's folder (it holds last.pt)
        self._reader: JobWorker | None = None  # re-reads the study when its folder changed
        self._read_again = False
        self.blocked = ""  # why Train and Resume wait (an ablation runs), "" when they may start
        self._was_busy = False
        self.tree = QTreeWidget()
        self.tree.setHeaderLabels(["recording", "frames", "labels"])
        self.tree.setColumnWidth(0, 135)
        self.tree.setColumnWidth(1, 45)
        self.data_note = QLabel()
        self.data_note.setWordWrap(True)
        self.form = TrainForm(core.devices_present())
        self.train_button = QPushButton("Train")
        self.stop_button = QPushButton("Stop")
        self.resume_button = QPushButton("Resume")
        self.train_button.setToolTip("Train a new run into the study's runs folder")
        self.stop_button.setToolTip("Stop after the current step; finished epochs are kept in last.pt")
        self.resume_button.setToolTip("Continue the stopped run exactly where it stopped")
        self.train_button.clicked.connect(self.train)
        self.stop_button.clicked.connect(self.stop)
        self.resume_button.clicked.connect(self.resume)
        self.progress = QProgressBar()
        self.progress.setRange(0, 1000)
        self.progress.setTextVisible(False)
        self.progress.setVisible(False)  # shown while a run trains
        self.status = QLabel()
        self.error = QLabel()
        self.error.setWordWrap(True)
        self.error.setStyleSheet("color:#b00020; font-weight:bold;")
        self.error.setTextInteractionFlags(Qt.TextSelectableByMouse)
        self.curves = CurvesView()
        self.curves_title = QLabel()
        buttons = QHBoxLayout()
        for b in (self.train_button, self.stop_button, self.resume_button):
            buttons.addWidget(b)
        left = QWidget()
        lv = QVBoxLayout(left)
        lv.addWidget(QLabel("<b>Recordings by subject</b>"))
        lv.addWidget(self.tree, 1)
        lv.addWidget(self.data_note)
        lv.addWidget(QLabel("<b>Training</b>"))
        lv.addWidget(self.form)
        lv.addLayout(buttons)
        lv.addWidget(self.progress)
        lv.addWidget(self.status)
        lv.addWidget(self.error)
        right = QWidget()
        rv = QVBoxLayout(right)
        rv.addWidget(self.curves_title)
        rv.addWidget(self.curves, 1)
        split = QSplitter()
        split.addWidget(left)
        split.addWidget(right)
        split.setSizes([480, 800])
        layout = QVBoxLayout(self)
        layout.addWidget(split)
        self.refresh()

    # -- the study ----------------------------------------------------------------------------
    def set_study(self, study) -> None:
        self.study = study
        self.refresh()

    def refresh(self) -> None:
        """Re-read the study now (at the start, and in tests); a change seen later: :meth:`refresh_later`."""
        self._show_study(*_read_study(self.study))

    def refresh_later(self) -> None:
        """Re-read the study off the GUI thread (the study's folder changed) and show it when read."""
        if self._reader is not None:
            self._read_again = True
            return
        study, self._read_again = self.study, False
        self._reader = JobWorker(lambda stop: _reading(study), "study reading", self)
        self._reader.finished.connect(lambda read, study=study: self._read(study, read))
        self._reader.failed.connect(lambda text: self._read(study, None))
        self._reader.start()

    def _read(self, study, read) -> None:
        self._reader = None
        if read is not None and study is self.study:
            self._show_study(*read)
        if self._read_again:
            self.refresh_later()

    def _show_study(self, statuses, latest, resumable) -> None:
        self.statuses = statuses
        self.tree.clear()
        grey = QBrush(QColor("#999"))
        for subject, items in core.by_subject(self.statuses).items():
            usable = [s for s in items if s.usable]
            node = QTreeWidgetItem([subject, str(sum(s.n_frames for s in items)),
                                    f"{len(usable)} of {len(items)} labelled"])
            for s in items:
                child = QTreeWidgetItem([s.path.name, str(s.n_frames), s.describe()])
                child.setToolTip(2, s.describe())
                if not s.usable:
                    for c in range(3):
                        child.setForeground(c, grey)
                node.addChild(child)
            self.tree.addTopLevelItem(node)
            node.setExpanded(True)
        for column in (0, 1):
            self.tree.resizeColumnToContents(column)
        used = [s for s in self.statuses if s.usable]
        left_out = len(self.statuses) - len(used)
        subjects = sorted({s.subject for s in used})
        self.form.set_subjects(subjects)
        if not self.statuses:
            self.data_note.setText("This study has no recordings yet: record in the Acquire tab (or `usdemo simulate`).")
        else:
            note = f"Training uses {len(used)} recording(s) of {len(subjects)} subject(s)"
            self.data_note.setText(note + (f"; {left_out} without labels left out (greyed)." if left_out else "."))
        if self.worker is None:
            # What Resume continues comes from the runs folder (last.pt of a run that did not finish),
            # so it survives closing the window.
            self.resumable = resumable
            self.resume_button.setToolTip(f"Continue {resumable.name} exactly where it stopped (its last.pt)"
                                          if resumable else "No stopped run to continue in this study")
            if latest is not None:
                self.curves.set_history(latest.history, latest.name)
                self.curves_title.setText(f"Curves of the latest run, <b>{latest.name}</b> ({latest.status()})")
            self._buttons()

    # -- training -----------------------------------------------------------------------------
    def _buttons(self) -> None:
        busy = self.worker is not None
        self.train_button.setEnabled(not busy and not self.blocked)
        self.stop_button.setEnabled(busy)
        self.resume_button.setEnabled(not busy and not self.blocked and self.resumable is not None)
        if busy != self._was_busy:
            self._was_busy = busy
            self.running_changed.emit(busy)

    def set_blocked(self, why: str) -> None:
        """``why`` Train and Resume must wait (another training runs), or "" when they may start again."""
        self.blocked = why
        if self.worker is None:
            self.status.setText(why if why else ("" if self.status.text().startswith("an ablation is running")
                                                 else self.status.text()))
        self._buttons()

    def _fail(self, text: str) -> None:
        self.error.setText(text)
        self.status.setText("")
        self.message.emit("error", text)

    def train(self) -> None:
        self.error.setText("")
        if self.blocked:
            self._fail(self.blocked)
            return
        try:
            data = core.training_data(self.statuses, self.form.split_kind)
            label = self.form.variant.currentData() + ("-kfold" if self.form.split_kind == "kfold" else "")
            out = core.new_run_dir(self.study.runs_dir, label)
            cfg = self.form.config(data, str(out)).validated()
        except UsdemoError as exc:
            self._fail(str(exc))
            return
        if self.form.split_kind == "kfold":
            k = min(self.form.folds.value(), len({s.subject for s in self.statuses if s.usable}))
            self._start(lambda stop: core.kfold_job(cfg, k, stop), out, (cfg.warm_epochs + cfg.epochs) * k, cfg.batch_size)
        else:
            self._start(lambda stop: core.train_job(cfg, stop), out, cfg.warm_epochs + cfg.epochs, cfg.batch_size)

    def resume(self) -> None:
        from usdemo.model.train import resume_config

        self.error.setText("")
        if self.blocked:
            self._fail(self.blocked)
            return
        run = self.resumable
        try:
            cfg = resume_config(run / "last.pt", device=self.form.device.currentData())
        except UsdemoError as exc:
            self._fail(str(exc))
            return
        done = len(core.read_history(run))
        self.curves.set_history(core.read_history(run), run.name)
        self._start(lambda stop: core.train_job(cfg, stop), run, cfg.warm_epochs + cfg.epochs, cfg.batch_size,
                    keep_curves=True, done=done)

    def _start(self, make_job, out: Path, epochs: int, batch: int, keep_curves: bool = False, done: int = 0) -> None:
        self.current_out = out
        self.clock = core.TrainingClock(epochs, batch)
        self.clock.epochs_done = done
        if not keep_curves:
            self.curves.set_history([], out.name)
        self.curves_title.setText(f"Training <b>{out.name}</b>")
        self.worker = JobWorker(make_job, name="training", parent=self)
        self.worker.progress.connect(self._progress)
        self.worker.finished.connect(self._finished)
        self.worker.failed.connect(self._failed)
        self.status.setText("starting…")
        self.progress.setValue(0)
        self.progress.setVisible(True)
        self.worker.start()
        self._buttons()

    def stop(self) -> None:
        if self.worker is not None:
            self.worker.stop()
            self.status.setText("stopping after the current step…")

    def _progress(self, record) -> None:
        self.clock.update(record)
        self.progress.setValue(int(1000 * self.clock.fraction))
        if record.kind == "epoch":
            # k-fold: every fold counts its epochs from 1; the curves run on through the folds.
            self.curves.add_epoch({**record.metrics, "global_epoch": len(self.curves.rows) + 1}
                                  if record.stage.startswith("fold") else record.metrics)
        if record.kind in ("step", "epoch"):
            where = f"{record.stage} epoch {record.epoch}/{record.epochs}"
            self.status.setText(f"{where}: {self.clock.describe()}")
        elif record.kind in ("prepare", "load"):
            self.status.setText(record.message or record.kind)

    def _finished(self, result) -> None:
        stopped = any(getattr(r, "stopped", False) for r in (result if isinstance(result, list) else [result]))
        out = self.current_out
        self.worker = None
        self.resumable = out if stopped and out is not None and (out / "last.pt").is_file() else None
        if stopped:
            self.status.setText(f"stopped: {out.name} keeps its finished epochs" +
                                ("; Resume continues it" if self.resumable else ""))
        else:
            self.progress.setValue(1000)
            self.status.setText(f"finished: {out.name}")
        self.message.emit("info", self.status.text())
        self._buttons()
        self.run_finished.emit(str(out))

    def _failed(self, text: str) -> None:
        self.worker = None
        self._fail(text)
        self._buttons()

    def shutdown(self) -> bool:
        if self.worker is not None:
            self.worker.close()
            self.worker = None
        if self._reader is not None:
            self._reader.detach()
            self._reader = None
        return True


def _read_study(study):
    """(recording statuses, the latest run, the newest stopped run's folder or None): what the view shows."""
    runs = core.list_runs(study.runs_dir)
    latest = next((r for r in runs if r.checkpoint is not None and r.config.get("variant") != "image"), None)
    stopped = next((r.path for r in runs if "/" not in r.name and not r.finished and (r.path / "last.pt").is_file()),
                   None)  # k-fold runs keep a last.pt per fold: they are started afresh, not resumed
    return core.recording_statuses(study), latest, stopped


def _reading(study):
    return _read_study(study)
    yield  # a job (usdemo.jobs) with no progress to report
