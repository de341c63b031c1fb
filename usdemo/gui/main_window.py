"""The application window: the study, three tabs (Acquire, Annotate, Model), a status bar."""

from __future__ import annotations

import logging
from typing import Protocol

import threading

from PySide6.QtCore import SignalInstance
from PySide6.QtGui import QAction, QKeySequence
from PySide6.QtWidgets import QFileDialog, QLabel, QMainWindow, QMessageBox, QTabWidget

from usdemo.acquire.rig import RigConfig
from usdemo.errors import UsdemoError
from usdemo.gui.acquire.tab import AcquireTab
from usdemo.gui.annotate.tab import AnnotateTab
from usdemo.gui.model.tab import ModelTab
from usdemo.gui.relay import call_in_gui, relay
from usdemo.gui.study_hub import StudyChange, StudyHub
from usdemo.study import Study, recent_studies

log = logging.getLogger(__name__)

TABS = ("acquire", "annotate", "model", "runs", "ablation", "guide")  # runs, ablation, guide: the Model tab's views


class Tab(Protocol):
    """What the window asks of a tab (every tab is a QWidget made with the study)."""

    message: SignalInstance  # (level, text): a line for the status bar

    def set_study(self, study: Study) -> None:
        """Show another study (raises UsdemoError when the tab cannot let go of this one)."""

    def study_changed(self, change: StudyChange) -> None:
        """Something in the study folder changed (recordings, labels, merges, runs; this window or another
        process wrote it): re-read what the tab shows. A tab that writes into the study says so on an
        optional ``study_written(kind, path)`` signal, and every tab hears it at once."""

    def shutdown(self) -> bool:
        """The window closes: release what the tab holds (True when all was released cleanly).

        A tab that must ask before the window may close (a recording runs) asks in an
        optional ``may_close() -> bool``, called for every tab before any is shut down.
        """


class MainWindow(QMainWindow):

    def __init__(self, study: Study, rig_config: RigConfig | None = None, autostart: bool = True):
        super().__init__()
        self.study = study
        self.read_only: str | None = None  # why nothing can be saved into the study shown, None when it can
        self.read_only_label = QLabel()
        self.read_only_label.setStyleSheet("color:#b00020; font-weight:bold;")
        self.read_only_label.hide()
        self.statusBar().addPermanentWidget(self.read_only_label)
        relay()  # made in the GUI thread before the writability probe posts through it
        self.tabs = QTabWidget()
        self.tabs.setDocumentMode(True)
        self.setCentralWidget(self.tabs)
        self.acquire = AcquireTab(study, rig_config, autostart=autostart)
        self.annotate = AnnotateTab(study)
        self.model = ModelTab(study, self.acquire.session)
        self._message_from = None  # the tab whose line the status bar shows (None: the window's own)
        for tab, title in zip(self.all_tabs(), ("Acquire", "Annotate", "Model")):
            tab.message.connect(lambda level, text, tab=tab: self.show_message(level, text, tab))
            self.tabs.addTab(tab, title)
        # One source of change for the study: every tab listens, none calls another to tell it news.
        self.hub = StudyHub(study, parent=self)
        for tab in self.all_tabs():
            self.hub.changed.connect(lambda change, tab=tab: self._tell(tab, change))
            written = getattr(tab, "study_written", None)
            if written is not None:
                written.connect(self.hub.announce)
        self.acquire.recording_saved.connect(lambda path: self.hub.announce("recordings", path))
        self.tabs.currentChanged.connect(self._tab_changed)
        self._build_menus()
        self._set_title()
        self.resize(1280, 800)
        self._check_writable()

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
        if not self.annotate.shutdown():
            return
        self.study = study
        self.hub.set_study(study)
        for tab in self.all_tabs():
            tab.set_study(study)
        self._set_title()
        self.show_message("info", f"study {study.root}")
        self._check_writable()

    def _check_writable(self) -> None:
        """Warn at once when the study cannot be written (tried in a thread: a slow share must not stall)."""
        study = self.study
        self.read_only = None
        self.read_only_label.hide()

        def probe():
            why = study.read_only()
            call_in_gui(self, self._read_only_known, study.root, why)  # not if the window closed meanwhile

        threading.Thread(target=probe, name="usdemo-writable", daemon=True).start()

    def _read_only_known(self, root, why) -> None:
        if root != self.study.root or why is None:
            return
        self.read_only = why
        self.read_only_label.setText("read-only study: nothing can be saved")
        self.read_only_label.setToolTip(why)
        self.read_only_label.show()
        self.show_message("warn", why)
        QMessageBox.warning(self, "Read-only study", why)

    def _tab_changed(self, index: int) -> None:
        if self._message_from is not None and self._message_from is not self.tabs.widget(index):
            self.statusBar().clearMessage()  # another tab's old line (an error kept until read) is not this tab's news
            self._message_from = None
        # The devices stream only while the Acquire tab is shown (or a recording is on); what that
        # changes is said after the old line went.
        self.acquire.set_shown(self.tabs.widget(index) is self.acquire, self.tabs.tabText(index))

    def all_tabs(self) -> tuple[Tab, ...]:
        return (self.acquire, self.annotate, self.model)

    def _tell(self, tab: Tab, change: StudyChange) -> None:
        try:
            tab.study_changed(change)
        except Exception:
            log.exception("%s could not take the study's change", type(tab).__name__)

    def _set_title(self) -> None:
        self.setWindowTitle(f"usdemo — {self.study.name}  ({self.study.root})")

    def show_tab(self, name: str) -> None:
        if name in ("runs", "ablation", "guide"):
            self.tabs.setCurrentWidget(self.model)
            self.model.show_view(name)
            return
        self.tabs.setCurrentIndex(TABS.index(name))

    def show_message(self, level: str, text: str, source=None) -> None:
        self._message_from = source
        prefix = {"error": "Error: ", "warn": "Warning: "}.get(level, "")
        self.statusBar().showMessage(prefix + text, 0 if level == "error" else 10000)

    # -- closing ------------------------------------------------------------------------------------
    def closeEvent(self, event) -> None:
        # Every question first: a "No" anywhere leaves every tab exactly as it was.
        for tab in self.all_tabs():
            ask = getattr(tab, "may_close", None)
            try:
                ok = ask() if ask is not None else True
            except Exception:
                log.exception("asking a tab before closing failed")
                ok = True  # a broken tab must not hold the window (and a recording) hostage
            if not ok:
                event.ignore()
                return
        # The window really closes now: release everything, the recording's file last but surely.
        self.hub.close()
        for tab in (self.annotate, self.model, self.acquire):
            try:
                if not tab.shutdown():
                    log.error("%s did not release everything cleanly", type(tab).__name__)
            except Exception:
                log.exception("closing a tab failed")
        event.accept()
