"""Use the Annotate tab as annotators do, in a real X window, and save the views docs/ show.

    xvfb-run -s "-screen 0 1600x1000x24" .venv/bin/python docs/img/annotate_shots.py docs/img

Makes a study in a temporary folder: one simulated 20 s recording (640 x 480) with two
markers, three simulated annotators' votes, a roster (the three annotators and carol,
the adjudicator). Then, driven by key and mouse events: an annotator labels blind while
holding 0 during playback; somebody types a name that is refused; carol reviews. Every
view is saved with ``widget.grab()``; the window is real (the xcb platform under Xvfb).
"""

from __future__ import annotations

import sys
import tempfile
import time
from pathlib import Path

import h5py
import numpy as np
from PySide6.QtCore import QEvent, Qt
from PySide6.QtGui import QKeyEvent
from PySide6.QtTest import QTest
from PySide6.QtWidgets import QApplication

from usdemo.annotate.roster import Roster
from usdemo.gui.annotate.tab import AnnotateTab
from usdemo.sim.annotators import simulate_annotators
from usdemo.sim.record import SimulateConfig, simulate_recording
from usdemo.study import Study

K = Qt.Key


def pump(seconds: float) -> None:
    end = time.monotonic() + seconds
    while time.monotonic() < end:
        QApplication.processEvents()
        time.sleep(0.01)


def wait(condition, timeout: float = 20.0) -> None:
    end = time.monotonic() + timeout
    while not condition():
        if time.monotonic() > end:
            raise SystemExit("the tab did not get there in time")
        QApplication.processEvents()
        time.sleep(0.01)


def send(widget, key, press=True, repeat=False) -> None:
    kind = QEvent.Type.KeyPress if press else QEvent.Type.KeyRelease
    QApplication.sendEvent(widget, QKeyEvent(kind, key, Qt.KeyboardModifier.NoModifier, "", repeat))


def make_study(root: Path) -> Study:
    study = Study.open(root / "kidney-study")
    path = study.recordings_dir / "S3_20261217-091500.h5"
    for _ in simulate_recording(path, SimulateConfig(subject=3, seconds=20.0, size=(640, 480), seed=3)):
        pass
    with h5py.File(path, "a") as f:  # two markers, as Ctrl+M sets them while recording
        events = f["events"]
        n = events.shape[0]
        events.resize((n + 2,))
        for k, (t_s, text) in enumerate(((6.0, "kidney in view"), (14.5, "probe slipped"))):
            row = np.zeros(1, dtype=events.dtype)
            row[0] = (int(t_s * 1e9), b"marker", text.encode())
            events[n + k] = row[0]
    names = simulate_annotators(path, n=3, seed=1, study=study.root)
    study.save_roster(Roster(list(names) + ["dana"], ["carol"]))
    return study


def main(out: Path) -> int:
    out.mkdir(parents=True, exist_ok=True)
    app = QApplication.instance() or QApplication(sys.argv)
    with tempfile.TemporaryDirectory() as tmp:
        study = make_study(Path(tmp))
        tab = AnnotateTab(study)
        tab.setWindowTitle("usdemo — Annotate")
        tab.resize(1500, 950)
        tab.show()
        wait(lambda: tab.displayed is not None)
        # dana picks her name from the roster and labels: keys, then 0 held while playing.
        tab.name_box.setCurrentIndex(tab.name_box.findText("dana"))
        tab.name_box.activated.emit(tab.name_box.currentIndex())
        wait(lambda: tab.session is not None)
        view = tab.frame_view
        view.setFocus()
        for _ in range(40):
            QTest.keyClick(view, K.Key_1)
        QTest.keyClick(view, K.Key_Space)
        send(view, K.Key_0)
        for k in range(20):  # the keyboard's auto-repeat, some pairs unmarked as on X11
            send(view, K.Key_0, press=False, repeat=k % 3 != 0)
            send(view, K.Key_0, repeat=k % 3 != 0)
            pump(0.04)
        wait(lambda: tab.session.cursor >= 110)
        send(view, K.Key_0, press=False)
        wait(lambda: tab.session.pending is None)
        QTest.keyClick(view, K.Key_Space)
        QTest.keyClick(view, K.Key_M)  # the next marker
        pump(0.5)
        tab.grab().save(str(out / "annotate-tab.png"))
        # Somebody types a name that is not allowed: nobody is labelling, dana's labels hidden.
        tab.name_edit.setFocus()
        tab.name_edit.selectAll()
        QTest.keyClicks(tab.name_edit, "Carol Smith")
        QTest.keyClick(tab.name_edit, K.Key_Return)
        pump(0.3)
        tab.grab().save(str(out / "annotate-refused.png"))
        # carol, the adjudicator, opens straight into review mode and picks a row.
        tab.name_box.setCurrentIndex(tab.name_box.findText("carol"))
        tab.name_box.activated.emit(tab.name_box.currentIndex())
        wait(lambda: tab.review_mode)
        pump(0.3)
        panel = tab.review_panel
        if panel.model.rowCount():
            row = min(2, panel.model.rowCount() - 1)
            panel.view.selectRow(row)
            panel.view.clicked.emit(panel.model.index(row, 0))
        wait(lambda: "Gwet" in panel.agreement.text(), timeout=60.0)  # computed in a worker
        pump(0.5)
        tab.grab().save(str(out / "annotate-review.png"))
        print(f"platform {app.platformName()}: wrote " + ", ".join(f"{out / n}" for n in ("annotate-tab.png", "annotate-refused.png", "annotate-review.png")))
        tab.shutdown()
    return 0


if __name__ == "__main__":
    raise SystemExit(main(Path(sys.argv[1]) if len(sys.argv) > 1 else Path("docs/img")))
