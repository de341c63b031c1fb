"""Shared fixtures for the GUI tests: a study and running Acquire tabs (Qt offscreen, tests/conftest.py)."""

from __future__ import annotations

import pytest
from gui_helpers import small_rig, wait_running

from usdemo.study import Study


@pytest.fixture(autouse=True)
def no_unanswered_dialogs(monkeypatch):
    """A message box nobody answers would block the test until its timeout (offscreen, no
    one sees it): it fails at once, saying which. A test that expects one patches it."""
    from PySide6.QtWidgets import QMessageBox

    def unexpected(kind):
        def box(parent, title, text, *args, **kwargs):
            raise AssertionError(f"unexpected {kind} dialog {title!r}: {text}")
        return box

    for kind in ("question", "warning", "critical", "information"):
        monkeypatch.setattr(QMessageBox, kind, unexpected(kind))


@pytest.fixture
def study(tmp_path):
    return Study.open(tmp_path / "study")


@pytest.fixture
def make_tab(qtbot, study):
    """make_tab(config=None) -> a shown AcquireTab whose rig is running; shut down afterwards."""
    from usdemo.gui.acquire.tab import AcquireTab

    tabs = []

    def make(config=None, running=True):
        tab = AcquireTab(study, config or small_rig())
        qtbot.addWidget(tab)
        tab.resize(1200, 760)
        tab.show()
        tabs.append(tab)
        if running:
            wait_running(qtbot, tab)
        return tab

    yield make
    for tab in tabs:
        tab.timer.stop()
        tab.session.shutdown()
