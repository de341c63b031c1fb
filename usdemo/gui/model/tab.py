"""The Model tab: train the quality model, see its runs, run the ablation, and watch the guidance it gives.

Four views over Qt-free core (usdemo.model.runs, usdemo.model, usdemo.guide.replay):
Train, Runs, Ablation and Guide. Every long piece of work is a job run by gui/worker.py; the
Runs and Guide views read the study off the GUI thread (gui/study_reader.py) and show it when read.
"""

from __future__ import annotations

from PySide6.QtCore import Signal
from PySide6.QtWidgets import QTabWidget, QVBoxLayout, QWidget

from usdemo.gui.model.ablation_view import AblationView
from usdemo.gui.model.guide_view import FIRST_DECISIONS, GuideView
from usdemo.gui.model.runs_view import RunsView
from usdemo.gui.model.train_view import TrainView
from usdemo.study import Study

VIEWS = ("train", "runs", "ablation", "guide")


class ModelTab(QWidget):
    message = Signal(str, str)  # (level, text) for the window's status bar
    study_written = Signal(str, str)  # (kind, path): a run or an evaluation was written (the window's StudyHub)

    def __init__(self, study: Study, rig_session=None, parent=None):
        super().__init__(parent)
        self.study = study
        self.train = TrainView(study)
        self.runs = RunsView(study)
        self.ablation = AblationView(study, self.train)
        self.guide = GuideView(study, rig_session)
        self.views = QTabWidget()
        for view, title in ((self.train, "Train"), (self.runs, "Runs"), (self.ablation, "Ablation"),
                            (self.guide, "Guide")):
            view.message.connect(self.message)
            self.views.addTab(view, title)
        # The study's changes (usdemo.gui.study_hub) reach every view: the shown one re-reads at once, the
        # others when next shown. A finished training or evaluation is announced to the whole window.
        self._stale: set[str] = set()
        self.train.run_finished.connect(lambda path: self._wrote("runs", path))
        self.runs.evaluated.connect(lambda _: self._wrote("runs", ""))
        # One training at a time: while one view trains, the other says so and waits.
        self.train.running_changed.connect(lambda on: self.ablation.set_blocked(
            "a training is running in the Train view: launch the ablation when it has finished or is stopped"
            if on else ""))
        self.ablation.running_changed.connect(lambda on: self.train.set_blocked(
            "an ablation is running (Ablation view): train when it has finished or is stopped" if on else ""))
        self.views.currentChanged.connect(self._view_changed)
        self._guide_opened = False
        self.guide.study_read.connect(self._open_guide)  # shown before its study was read: it opens a run now
        layout = QVBoxLayout(self)
        layout.setContentsMargins(0, 0, 0, 0)
        layout.addWidget(self.views)

    def show_view(self, name: str) -> None:
        self.views.setCurrentIndex(VIEWS.index(name))

    def _wrote(self, kind: str, path: str) -> None:
        self._stale.update({"runs", "guide"})  # a tab without a window (tests, scripts) stays right too
        self.study_written.emit(kind, path)

    def study_changed(self, change) -> None:
        """The study folder changed (recordings, labels, merges, runs; this window or another process)."""
        if change.any("recordings", "merges") or ("runs" in change and self.train.worker is None):
            self.train.refresh_later()  # off the GUI thread; during a training its own epochs are no news
        if change.any("recordings", "merges", "runs"):
            self._stale.update({"runs", "guide"})
        if "runs" in change:
            self._stale.add("ablation")
        if "recordings" in change:
            self.guide.set_study(self.study)  # a new recording can be guided on at once
            self._stale.discard("guide")
        self._view_changed(self.views.currentIndex())

    def _view_changed(self, index: int) -> None:
        # The guide loads a model: only when it is first looked at, never at start-up.
        name = VIEWS[index]
        if name == "ablation" and "ablation" in self._stale and self.ablation.worker is None:
            self._stale.discard("ablation")
            self.ablation.refresh()
        if name == "guide" and "guide" in self._stale:
            self._stale.discard("guide")
            self.guide.set_study(self.study)  # read off the GUI thread: the run opens when it is in
        if name == "guide":
            self._open_guide()
        elif name == "runs" and "runs" in self._stale and self.runs.worker is None:
            self._stale.discard("runs")
            self.runs.refresh()

    def _open_guide(self) -> None:
        """Open a run in the Guide view once it is shown and its study read (the newest read: a run may be new),
        unless it opened one already or guides live."""
        guide = self.guide
        if (VIEWS[self.views.currentIndex()] == "guide" and not self._guide_opened and not guide.reading
                and guide.runs and guide.worker is None):
            self._guide_opened = guide.load()

    def ready(self) -> bool:
        """For a screenshot: the shown view has read its study, and the guide view has made its first decisions
        (or has nothing to show)."""
        name = VIEWS[self.views.currentIndex()]
        if name == "runs":
            return self.runs.study_shown
        if name != "guide":
            return True
        if not self.guide.study_shown or self.guide.reading:
            return False
        if not self.guide.runs:
            return True
        if not self._guide_opened or self.guide.worker is not None or self.guide.guide is None:
            return False
        return len(self.guide.decisions) >= min(FIRST_DECISIONS, self.guide.guide.n_frames)

    def set_study(self, study: Study) -> None:
        self.study = study
        self._guide_opened = False
        for view in (self.train, self.runs, self.ablation, self.guide):
            view.set_study(study)

    def may_close(self) -> bool:
        """Asked before the window closes: a running training or ablation is stopped only if the user says so."""
        running = [what for what, view in (("a training", self.train), ("an ablation", self.ablation))
                   if view.worker is not None]
        if not running:
            return True
        from PySide6.QtWidgets import QMessageBox

        answer = QMessageBox.question(
            self, "Stop the training?",
            f"{' and '.join(running).capitalize()} is running. Stop it and quit? What it has finished stays in "
            "its run folder (last.pt).",
            QMessageBox.Yes | QMessageBox.No, QMessageBox.No)
        return answer == QMessageBox.Yes

    def shutdown(self) -> bool:
        return all([self.train.shutdown(), self.runs.shutdown(), self.ablation.shutdown(), self.guide.shutdown()])
