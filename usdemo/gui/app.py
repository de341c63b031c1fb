"""Start the GUI: the study, the window, and the offscreen screenshot mode."""

from __future__ import annotations

import logging
import sys
import time
import traceback
from pathlib import Path

from PySide6.QtCore import QtMsgType, QTimer, qInstallMessageHandler
from PySide6.QtWidgets import QApplication

from usdemo.acquire.rig import load_rig
from usdemo.errors import ConfigError, UsdemoError
from usdemo.gui.main_window import TABS, MainWindow
from usdemo.gui.study_dialog import StudyChooser
from usdemo.study import Study, recent_studies

log = logging.getLogger(__name__)

SCREENSHOT_SIZE = (1280, 800)
RIG_START_LIMIT_S = 90.0  # a screenshot is taken anyway if the rig is still not up by then


class Screenshot:
    """Grab the window after the live view has run ``wait_s`` seconds, save it, quit.

    For the Acquire tab the wait counts from when the rig is up (or has failed), so the
    picture shows live streams rather than "starting…" however slow the machine is.
    """

    def __init__(self, window: MainWindow, path: Path, tab: str, wait_s: float):
        self.window, self.path, self.tab, self.wait_s = window, path, tab, wait_s
        self.t_ready: float | None = None
        self.t_begin = time.monotonic()
        self.error = ""
        self.timer = QTimer()
        self.timer.timeout.connect(self._check)
        self.timer.start(100)

    def _ready(self) -> bool:
        if self.tab in ("model", "runs", "ablation", "guide"):
            return self.window.model.ready() or time.monotonic() - self.t_begin > RIG_START_LIMIT_S
        if self.tab != "acquire":
            return True
        return self.window.acquire.session.state != "starting" or time.monotonic() - self.t_begin > RIG_START_LIMIT_S

    def _check(self) -> None:
        now = time.monotonic()
        if self.t_ready is None:
            if not self._ready():
                return
            self.t_ready = now
        if now - self.t_ready < self.wait_s:
            return
        self.timer.stop()
        image = self.window.grab()
        if not image.save(str(self.path)):
            self.error = f"{self.path}: could not write the screenshot; check the folder and the .png name"
        self.window.close()
        QApplication.instance().quit()


# Qt's offscreen platform says this on every window resize; it is noise, not a problem.
_QUIET = ("This plugin does not support propagateSizeHints()",)


def _qt_messages(kind, context, text) -> None:
    if text in _QUIET:
        return
    if kind in (QtMsgType.QtWarningMsg, QtMsgType.QtCriticalMsg, QtMsgType.QtFatalMsg):
        print(f"Qt: {text}", file=sys.stderr)


def _choose_study(study_dir, screenshot) -> Study | None:
    if study_dir is not None:
        return Study.open(study_dir)
    if screenshot is not None:
        recent = recent_studies()
        if not recent:
            raise ConfigError("--screenshot needs --study DIR (there is no recent study to show)")
        return Study.open(recent[0], create=False)
    chooser = StudyChooser()
    if not chooser.exec():
        return None
    return chooser.study


def collect_in_gui_thread(interval_s: float = 1.0):
    """Python's cyclic garbage collector only in the GUI thread, on a timer (pyqtgraph's GarbageCollector).

    Left automatic, a collection runs in whichever thread allocates when a threshold is crossed: a job's or a
    device's thread then finalizes a cycle holding Qt widgets and destroys them there. ~QObject in a thread
    that is not theirs waits for the GIL while the GUI thread waits on Qt: the window hangs for good (seen in
    the test suite: a rig job's thread in ``gc_collect_main -> QObject::~QObject -> GilState::acquire``).
    Returns the collector; keep it (its timer) as long as the app runs."""
    from pyqtgraph.util.garbage_collector import GarbageCollector

    return GarbageCollector(interval=interval_s)


def run_gui(study_dir: str | Path | None = None, rig_path: str | Path | None = None,
            screenshot: str | Path | None = None, tab: str = "acquire", wait_s: float = 2.0) -> int:
    """Open the window (after asking for a study unless ``study_dir``); return the exit status."""
    if tab not in TABS:
        raise ConfigError(f"--tab must be one of {', '.join(TABS)}, not {tab!r}")
    if screenshot is not None:
        screenshot = Path(screenshot)
        if screenshot.suffix.lower() != ".png":
            raise ConfigError(f"{screenshot}: the screenshot is written as PNG; name it FILE.png")
        if not screenshot.parent.is_dir():
            raise ConfigError(f"{screenshot}: folder {screenshot.parent} does not exist; create it first")
    rig_config = load_rig(rig_path) if rig_path else None
    qInstallMessageHandler(_qt_messages)
    app = QApplication.instance() or QApplication([sys.argv[0] if sys.argv else "usdemo"])
    app.setApplicationName("usdemo")
    collector = collect_in_gui_thread()  # noqa: F841  (held for the app's life)
    study = _choose_study(study_dir, screenshot)
    if study is None:
        return 0  # the user quit at the study question
    window = MainWindow(study, rig_config)
    window.show_tab(tab)
    shot = None
    if screenshot is not None:
        window.resize(*SCREENSHOT_SIZE)
        shot = Screenshot(window, screenshot, tab, wait_s)
    old_hook = sys.excepthook
    sys.excepthook = _show_in(window, old_hook)
    try:
        window.show()
        status = app.exec()
    finally:
        sys.excepthook = old_hook
    if shot is not None and shot.error:
        raise UsdemoError(shot.error)
    return int(status)


def _show_in(window: MainWindow, fallback):
    """An uncaught exception in a Qt callback: logged, shown in the status bar, window kept."""

    def hook(kind, exc, tb):
        if issubclass(kind, KeyboardInterrupt):
            return fallback(kind, exc, tb)
        log.error("uncaught: %s", "".join(traceback.format_exception(kind, exc, tb)))
        text = str(exc) if isinstance(exc, UsdemoError) else f"internal error: {kind.__name__}: {exc}"
        try:
            window.show_message("error", text)
        except RuntimeError:  # the window is already gone
            pass

    return hook
