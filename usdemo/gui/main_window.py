"""The application window: the study, three tabs (Acquire, Annotate, Model), a status bar."""

from __future__ import annotations

import importlib
import logging

from PySide6.QtCore import Qt
from PySide6.QtGui import QAction, QKeySequence
from PySide6.QtWidgets import QFileDialog, QLabel, QMainWindow, QMessageBox, QTabWidget, QWidget

from usdemo.acquire.rig import RigConfig
from usdemo.errors import UsdemoError
from usdemo.gui.acquire_tab import AcquireTab
from usdemo.study import Study, recent_studies

log = logging.getLogger(__name__)

TABS = ("acquire", "annotate", "model")
ANNOTATE_MODULE = "usdemo.gui.annotate_tab"


def _placeholder(text: str) -> QLabel:
    label = QLabel(text)
    label.setAlignment(Qt.AlignCenter)
    label.setWordWrap(True)
    label.setStyleSheet("font-size:13pt; color:#444; padding:40px;")
    return label


def make_annotate_tab(study: Study) -> QWidget:
    """The Annotate tab, or a plain note while its module is not there yet."""
    try:
        module = importlib.import_module(ANNOTATE_MODULE)
    except ImportError as exc:
        if exc.name != ANNOTATE_MODULE:
            raise  # the tab exists but something it needs is broken: that is a bug to see
        return _placeholder("Annotate: labelling frames good / bad is not part of this version yet.\n"
                            "Recordings made here can be labelled with `usdemo labels`.")  # product text only
    return module.AnnotateTab(study)


def make_model_tab() -> QWidget:
    return _placeholder("Model: training and evaluating the image-quality model is not part of this version yet.\n"
                        "Its issue has not landed.")


class MainWindow(QMainWindow):
    def __init__(self, study: Study, rig_config: RigConfig | None = None, autostart: bool = True):
        super().__init__()
        self.study = study
        self.tabs = QTabWidget()
        self.tabs.setDocumentMode(True)
        self.setCentralWidget(self.tabs)
        self.acquire = AcquireTab(study, rig_config, autostart=autostart)
        self.acquire.message.connect(self.show_message)
        self.acquire.recording_saved.connect(self._recording_saved)
        self.annotate = make_annotate_tab(study)
        self._connect_annotate()
        self.model = make_model_tab()
        self.tabs.addTab(self.acquire, "Acquire")
        self.tabs.addTab(self.annotate, "Annotate")
        self.tabs.addTab(self.model, "Model")
        self._build_menus()
        self._set_title()
        self.resize(1280, 800)

    # -- menus and the study -------------------------------------------------------------------
    def _build_menus(self) -> None:
        menu = self.menuBar().addMenu("&Study")
        for text, slot, keys in (("&New study…", self._new_study, QKeySequence.New),
                                 ("&Open study…", self._open_study, QKeySequence.Open)):
            action = QAction(text, self)
            action.setShortcut(keys)
            action.triggered.connect(slot)
            menu.addAction(action)
        self.recent_menu = menu.addMenu("&Recent studies")
        self.recent_menu.aboutToShow.connect(self._fill_recent)
        self._fill_recent()
        menu.addSeparator()
        quit_action = QAction("&Quit", self)
        quit_action.setShortcut(QKeySequence.Quit)
        quit_action.triggered.connect(self.close)
        menu.addAction(quit_action)

    def _fill_recent(self) -> None:
        self.recent_menu.clear()
        studies = recent_studies()
        if not studies:
            self.recent_menu.addAction("(none yet)").setEnabled(False)
        for path in studies:
            action = self.recent_menu.addAction(str(path))
            action.triggered.connect(lambda _=False, p=path: self.switch_study(p))

    def _new_study(self) -> None:
        folder = QFileDialog.getExistingDirectory(self, "Folder for the new study (create one in the dialog)")
        if folder:
            self.switch_study(folder)

    def _open_study(self) -> None:
        folder = QFileDialog.getExistingDirectory(self, "Open a study folder")
        if folder:
            self.switch_study(folder, create=False)

    def switch_study(self, root, create: bool = True) -> None:
        """Open another study; the rig keeps running, the Annotate tab is rebuilt for it."""
        try:
            if self.acquire.session.recording:
                raise UsdemoError("stop the recording before opening another study")
            study = Study.open(root, create=create)
        except UsdemoError as exc:
            self.show_message("error", str(exc))
            QMessageBox.warning(self, "Cannot open the study", str(exc))
            return
        shutdown = getattr(self.annotate, "shutdown", None)
        if shutdown is not None and not shutdown():
            return
        self.study = study
        self.acquire.set_study(study)
        index = self.tabs.indexOf(self.annotate)
        self.tabs.removeTab(index)
        self.annotate.deleteLater()
        self.annotate = make_annotate_tab(study)
        self._connect_annotate()
        self.tabs.insertTab(index, self.annotate, "Annotate")
        self._set_title()
        self.show_message("info", f"study {study.root}")

    def _connect_annotate(self) -> None:
        status = getattr(self.annotate, "status", None)
        if status is not None:
            status.connect(lambda text: self.show_message("info", text))

    def _recording_saved(self, path: str) -> None:
        refresh = getattr(self.annotate, "refresh_recordings", None)
        if refresh is not None:
            try:
                refresh()  # the new recording is ready to label
            except Exception:
                log.exception("the Annotate tab could not list the new recording")

    def _set_title(self) -> None:
        self.setWindowTitle(f"usdemo — {self.study.name}  ({self.study.root})")

    def show_tab(self, name: str) -> None:
        self.tabs.setCurrentIndex(TABS.index(name))

    def show_message(self, level: str, text: str) -> None:
        prefix = {"error": "Error: ", "warn": "Warning: "}.get(level, "")
        self.statusBar().showMessage(prefix + text, 0 if level == "error" else 10000)

    # -- closing ------------------------------------------------------------------------------------
    def closeEvent(self, event) -> None:
        # The Annotate tab first: cancelling there must not have stopped a recording already.
        for tab in (self.annotate, self.model, self.acquire):
            shutdown = getattr(tab, "shutdown", None)
            if shutdown is None:
                continue
            try:
                ok = shutdown()
            except Exception:
                log.exception("closing a tab failed")
                ok = True  # a broken tab must not hold the window (and a recording) hostage
            if not ok:
                event.ignore()
                return
        event.accept()
