"""Use the Acquire tab as a sonographer would, in a real X window, and save what it shows.

Run under an X server (Xvfb is enough)::

    xvfb-run -s "-screen 0 1400x900x24" .venv/bin/python bench/tour_acquire.py --out docs/img --json tour.json

It opens the window on a fresh study with the simulated rig, and with mouse and keyboard
events: presses Record with no subject, types the subject, records, hovers the probe pose card
(its tooltip holds the precise figures), stops, and answers "No" when the window asks
whether to stop a second recording on quit. It saves a screenshot at each step
(``acquire-*.png``) and writes what each view said (cards, summary line, form) with the
git commit to ``--json``: the pictures in docs/gui.md come from this script.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import tempfile
import time
from pathlib import Path

from _common import ROOT, commit_label


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", type=Path, default=ROOT / "docs" / "img", help="folder for the PNG files")
    parser.add_argument("--json", type=Path, help="write what each view showed here")
    parser.add_argument("--record-s", type=float, default=6.0, help="length of the recording (default 6 s)")
    args = parser.parse_args()
    source = commit_label()  # before the pictures are written over
    if os.environ.get("QT_QPA_PLATFORM", "xcb") != "xcb" or not os.environ.get("DISPLAY"):
        print("run this under an X server (e.g. xvfb-run); it shows a real window", file=sys.stderr)
        return 2
    os.environ.setdefault("USDEMO_CONFIG_DIR", tempfile.mkdtemp(prefix="usdemo-tour-config-"))

    from PySide6.QtCore import QPoint, Qt
    from PySide6.QtTest import QTest
    from PySide6.QtWidgets import QApplication, QMessageBox, QToolTip

    from usdemo.acquire.rig import simulated_config
    from usdemo.gui.main_window import MainWindow
    from usdemo.study import Study

    app = QApplication([sys.argv[0]])
    from usdemo.gui.app import collect_in_gui_thread
    collector = collect_in_gui_thread()  # noqa: F841  (the cyclic GC only in the GUI thread, as in the app)
    study = Study.open(Path(tempfile.mkdtemp(prefix="usdemo-tour-")) / "kidney-study")
    window = MainWindow(study, simulated_config(video_size=(320, 240), video_fps=30.0))
    window.resize(1280, 800)
    window.show()
    window.activateWindow()
    tab, panel = window.acquire, window.acquire.panel
    seen: dict[str, dict] = {}

    def wait_for(condition, timeout_s: float = 60.0) -> None:
        deadline = time.monotonic() + timeout_s
        while not condition():
            if time.monotonic() > deadline:
                raise SystemExit(f"the window did not get there in {timeout_s:.0f} s")
            QTest.qWait(50)

    def settle(seconds: float) -> None:
        deadline = time.monotonic() + seconds
        while time.monotonic() < deadline:
            QTest.qWait(50)

    def shot(name: str, what: str, screen: bool = False) -> None:
        QTest.qWait(300)  # two status refreshes: what is drawn is what the state says
        image = window.screen().grabWindow(0) if screen else window.grab()
        if screen:
            g = window.frameGeometry()
            image = image.copy(g.x(), g.y(), g.width(), g.height())
        path = args.out / f"acquire-{name}.png"
        image.save(str(path))
        seen[name] = {
            "file": str(path.relative_to(ROOT)) if path.is_relative_to(ROOT) else str(path), "what": what,
            "summary": tab.devices.summary.text(), "banner": tab.banner.text() if tab.banner.isVisible() else "",
            "cards": {n: {"word": r.word.text(), "detail": r.detail.text(), "level": r.light.level}
                      for n, r in tab.devices.rows.items()},
            "form": {"subject": panel.subject.text(), "operator": panel.operator.text(),
                     "notes": panel.notes.toPlainText(), "read_only": panel.subject.isReadOnly(),
                     "same_subject": panel.same_subject.text() if panel.same_subject.isVisible() else ""},
            "recording": {"state": panel.rec_label.text(), "size": panel.size.text(), "free": panel.free.text(),
                          "time_left": panel.time_left.text(), "last": panel.last.text()},
        }
        print(f"{name}: {seen[name]['summary']} | {what}")

    args.out.mkdir(parents=True, exist_ok=True)
    wait_for(lambda: tab.session.state == "running" and panel.record_button.isEnabled())
    settle(4.0)  # past the start-up of every stream
    shot("idle", "the rig is running, nothing recorded yet")

    QTest.mouseClick(panel.record_button, Qt.LeftButton)  # no subject yet
    wait_for(lambda: tab.banner.isVisible())
    shot("no-subject", "Record pressed with no subject: refused, the field outlined, the layout unmoved")

    QTest.mouseClick(panel.subject, Qt.LeftButton)
    QTest.keyClicks(panel.subject, "S07")
    QTest.mouseClick(panel.operator, Qt.LeftButton)
    QTest.keyClicks(panel.operator, "sonographer A")
    QTest.mouseClick(panel.notes, Qt.LeftButton)
    QTest.keyClicks(panel.notes, "left kidney, supine")
    QTest.mouseClick(panel.record_button, Qt.LeftButton)
    wait_for(lambda: panel.state == "recording")
    settle(args.record_s)
    shot("recording", f"{args.record_s:g} s into the recording: the form read-only, size and time left")

    card = tab.devices.rows["imu"]
    QTest.mouseMove(card, QPoint(card.width() // 2, card.height() // 2))
    QToolTip.showText(card.mapToGlobal(QPoint(card.width() // 2, card.height() // 2)), card.toolTip(), card)
    shot("tooltip", "the probe pose card's tooltip: the precise figures", screen=True)
    QToolTip.hideText()

    QTest.mouseClick(panel.stop_button, Qt.LeftButton)
    wait_for(lambda: tab.session.recorder is None and panel.state == "idle")
    shot("stopped", "after Stop: the form asks for the next subject, no alarm")

    window.annotate.open_recording(study.recordings()[0])  # an annotator opens the new recording meanwhile
    QTest.mouseClick(panel.same_subject, Qt.LeftButton)
    QTest.mouseClick(panel.record_button, Qt.LeftButton)
    wait_for(lambda: panel.state == "recording")
    settle(1.0)
    QMessageBox.question = staticmethod(lambda *a, **k: QMessageBox.No)  # the sonographer answers "No"
    window.close()
    alive = {"window_visible": window.isVisible(), "recording": panel.state,
             "annotate_has_recording": window.annotate.ref is not None,
             "annotate_frame_cache_open": window.annotate.cache is not None}
    print(f"quit answered No: {alive}")
    QMessageBox.question = staticmethod(lambda *a, **k: QMessageBox.Yes)
    window.close()
    if args.json:
        args.json.write_text(json.dumps({"commit": source, "rig": "simulated, 320x240 at 30 fps",
                                         "views": seen, "quit_no": alive}, indent=2))
    app.quit()
    return 0


if __name__ == "__main__":
    sys.exit(main())
