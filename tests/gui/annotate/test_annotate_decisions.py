"""Whoever looks at a decision sees who made it: "decided 1 by chief", in the table, the frame's line and the
core's text, for the adjudicator who made it and for another one who reviews later."""

from __future__ import annotations

from PySide6.QtCore import QEvent, Qt
from PySide6.QtGui import QKeyEvent
from PySide6.QtWidgets import QApplication

from usdemo.annotate import BAD, GOOD


def _key(tab, k):
    QApplication.sendEvent(tab.frame_view, QKeyEvent(QEvent.Type.KeyPress, k, Qt.KeyboardModifier.NoModifier, "", False))
    QApplication.sendEvent(tab.frame_view, QKeyEvent(QEvent.Type.KeyRelease, k, Qt.KeyboardModifier.NoModifier, "", False))


def _results(panel):
    last = panel.model.columnCount() - 1
    return [panel.model.data(panel.model.index(r, last)) for r in range(panel.model.rowCount())]


def test_a_decision_names_its_adjudicator_wherever_it_is_shown(qtbot, make_annotate):
    chief = make_annotate("chief")  # votes on nothing: may decide
    ref, n = chief.ref, chief.ref.n_frames
    for name, good in (("bob", 20), ("dan", 30)):  # frames 21-30 (from 1): bob 0, dan 1, a tie
        with chief.store.open(ref, name) as theirs:
            theirs.set_runs([(0, good, GOOD), (good, n, BAD)])
    assert chief.set_review_mode(True)
    tie = next(d for d in chief.review.disagreements if d.start == 20)
    assert tie.stop == 30 and not tie.decided
    chief._select_run(tie.start, tie.stop)
    _key(chief, Qt.Key.Key_1)
    decided = next(d for d in chief.review.disagreements if d.start == 20)
    assert decided.decided and decided.deciders == ("chief",)
    assert decided.outcome == "decided 1 by chief" and decided.text(chief.review.names).endswith("→ decided 1 by chief")
    assert "decided 1 by chief" in _results(chief.review_panel)
    chief.session.go_to(25)
    assert "merged: 1 (decided by chief)" in chief.detail.text()
    chief.shutdown()

    eve = make_annotate("eve")  # another adjudicator reviewing afterwards sees whose decision it is
    assert eve.set_review_mode(True)
    assert "decided 1 by chief" in _results(eve.review_panel)
    eve.session.go_to(25)
    assert "(decided by chief)" in eve.detail.text()
