"""A study on a read-only file system (a real read-only bind mount): the window warns at open, and every tab
says in one line what failed and what to do; no tab claims a label or a recording was saved."""

from __future__ import annotations

import shutil
import subprocess

import numpy as np
import pytest
from PySide6.QtCore import Qt

from usdemo.annotate import ABSENT

TIMEOUT_MS = 120_000


def _mount_read_only(folder) -> bool:
    if shutil.which("mount") is None:
        return False
    binds = [["mount", "--bind", str(folder), str(folder)], ["mount", "-o", "remount,ro,bind", str(folder)]]
    for command in binds:
        if subprocess.run(command, capture_output=True).returncode != 0:
            subprocess.run(["umount", str(folder)], capture_output=True)
            return False
    return True


@pytest.fixture
def read_only(study):
    """The phantom study, mounted read-only where this machine allows a bind mount (root on Linux)."""
    if not _mount_read_only(study.root):
        pytest.skip("needs a read-only bind mount (mount --bind, as root): not allowed here")
    try:
        (study.root / "probe").touch()
    except OSError:
        pass
    else:
        subprocess.run(["umount", str(study.root)], capture_output=True)
        pytest.skip("the bind mount is not read-only here")
    yield study
    assert subprocess.run(["umount", str(study.root)], capture_output=True).returncode == 0


def _one_line(text: str) -> None:
    assert text and "\n" not in text and "errno" not in text.lower() and "internal error" not in text, text


def test_a_read_only_study_is_said_at_open_and_in_each_tab(qtbot, read_only, monkeypatch):
    from PySide6.QtWidgets import QMessageBox

    from usdemo.gui.main_window import MainWindow

    warned = []
    monkeypatch.setattr(QMessageBox, "warning", lambda parent, title, text, *a, **k: warned.append((title, text)))
    window = MainWindow(read_only, autostart=False)
    qtbot.addWidget(window)
    window.show()
    qtbot.waitUntil(lambda: bool(warned), timeout=TIMEOUT_MS)
    assert warned[0][0] == "Read-only study" and "Study > Open study" in warned[0][1]
    assert window.read_only_label.isVisible() and "read-only" in window.read_only_label.text()

    annotate = window.annotate  # the Annotate tab never says a label is saved when none can be
    window.show_tab("annotate")
    annotate.set_annotator("ana")
    assert "cannot be saved" in annotate.message_label.text()
    assert "every label is saved" not in annotate.message_label.text()
    annotate.open_recording(read_only.recordings_dir / "EXT-01_import.h5")
    qtbot.keyClick(annotate.frame_view, Qt.Key.Key_1)
    said = annotate.message_label.text()
    _one_line(said)
    assert "labels cannot be saved" in said and "read-only" in said
    assert "every label is saved" not in said
    assert annotate.labels is None or (annotate.labels.labels == ABSENT).all()
    assert window.statusBar().currentMessage().endswith(said)
    assert not annotate.save_merged()
    _one_line(annotate.message_label.text())

    train = window.model.train  # Train: the same one line, no traceback text
    window.show_tab("model")
    from test_model_tab import _tiny

    _tiny(train.form, epochs=1)
    qtbot.mouseClick(train.train_button, Qt.LeftButton)
    qtbot.waitUntil(lambda: train.worker is None, timeout=TIMEOUT_MS)
    _one_line(train.error.text())
    assert "read-only" in train.error.text()
    window.close()


def test_recording_into_a_read_only_study_says_what_to_do(qtbot, read_only, make_tab):
    from gui_helpers import wait_ready

    tab = make_tab()
    tab.panel.subject.setText("S01")
    wait_ready(qtbot, tab)
    qtbot.mouseClick(tab.panel.record_button, Qt.LeftButton)
    qtbot.waitUntil(lambda: "did not start" in tab.banner.text(), timeout=TIMEOUT_MS)
    _one_line(tab.banner.text())
    assert "read-only" in tab.banner.text() and not tab.session.recording
    banner = tab.banner
    assert banner.heightForWidth(banner.width()) <= banner.height(), "the banner's line is cut"
    assert not list(read_only.recordings_dir.glob("S01*"))
