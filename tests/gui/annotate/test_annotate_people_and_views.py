"""The Annotate tab as annotators met it in a real window (issue 16): who is labelling, held
keys under auto-repeat, roles, a new recording, markers, the review panel, plots, words."""

from __future__ import annotations

import shutil

import h5py
import numpy as np
import pytest
from PySide6.QtCore import QEvent, Qt
from PySide6.QtGui import QKeyEvent
from PySide6.QtWidgets import QApplication

from usdemo.annotate import ABSENT, BAD, GOOD
from usdemo.annotate.roster import ADJUDICATOR, Roster
from usdemo.gui.annotate.tab import AnnotateTab
from usdemo.gui.palette import FORCE_COLOURS

K = Qt.Key
CTRL = Qt.KeyboardModifier.ControlModifier


def key(tab, k, press=True, repeat=False, modifiers=Qt.KeyboardModifier.NoModifier):
    kind = QEvent.Type.KeyPress if press else QEvent.Type.KeyRelease
    QApplication.sendEvent(tab.frame_view, QKeyEvent(kind, k, modifiers, "", repeat))


def lane_titles(tab) -> list[str]:
    return tab.timeline.lane_titles()


# -- 1: a refused name leaves nobody labelling -------------------------------------------
def test_a_refused_name_leaves_nobody_labelling_and_labels_go_nowhere(qtbot, make_annotate):
    tab = make_annotate("bob")
    qtbot.keyClick(tab.frame_view, K.Key_1)
    bob = tab.store.read(tab.ref, "bob").labels.copy()
    assert lane_titles(tab) == ["bob (you)"]
    tab.name_edit.setFocus()
    tab.name_edit.selectAll()
    qtbot.keyClicks(tab.name_edit, "C")  # typing a new name hides bob's labels at once
    assert tab.annotator is None and "bob (you)" not in lane_titles(tab)
    qtbot.keyClicks(tab.name_edit, "arol Smith")
    qtbot.keyClick(tab.name_edit, K.Key_Return)
    assert tab.annotator is None and tab.session is None
    assert "not allowed" in tab.message_label.text() and "Nobody is labelling" in tab.message_label.text()
    assert "nobody is labelling" in tab.progress.format()
    key(tab, K.Key_0)
    key(tab, K.Key_0, press=False)
    assert (tab.store.read(tab.ref, "bob").labels == bob).all()  # nothing went to bob's journal
    assert "bob (you)" not in lane_titles(tab) and "not labelled" in tab.badge.text()


# -- 3: a held key under auto-repeat is one action over every frame -----------------------
def test_a_held_key_under_x11_auto_repeat_is_one_action_over_every_frame(qtbot, make_annotate):
    tab = make_annotate()
    tab.session.go_to(5)
    qtbot.keyClick(tab.frame_view, K.Key_Space)
    key(tab, K.Key_0)
    for k in range(6):
        # X11 repeats a held key as release + press; Qt marks the pair only when it saw both
        # queued, so under load some pairs come unmarked: they are not new presses either.
        marked = k % 2 == 0
        key(tab, K.Key_0, press=False, repeat=marked)
        key(tab, K.Key_0, repeat=marked)
        if k == 3:
            tab.session.go_to(tab.session.cursor + 4)  # frames the display skipped
    qtbot.waitUntil(lambda: tab.session.cursor >= 20, timeout=10_000)
    n_ops = len(tab.labels.ops)
    key(tab, K.Key_0, press=False)  # the real release
    released = tab.session.cursor
    qtbot.waitUntil(lambda: tab.session.pending is None, timeout=5_000)
    qtbot.keyClick(tab.frame_view, K.Key_Space)
    bad = np.flatnonzero(tab.labels.labels == BAD)
    assert len(tab.labels.ops) == n_ops + 1 and tab.labels.ops[-1]["source"] == "hold"
    assert bad[0] == 5 and bad[-1] == released and bad.size == released - 4  # no frame left out
    qtbot.keyClick(tab.frame_view, K.Key_Z, CTRL)  # one Ctrl+Z undoes the whole hold
    assert (tab.labels.labels == ABSENT).all()


def test_another_key_ends_a_hold_at_the_release_at_once(qtbot, make_annotate):
    tab = make_annotate()
    qtbot.keyClick(tab.frame_view, K.Key_Space)
    key(tab, K.Key_1)
    qtbot.waitUntil(lambda: tab.session.cursor >= 6, timeout=10_000)
    key(tab, K.Key_1, press=False)
    released = tab.session.cursor
    qtbot.keyClick(tab.frame_view, K.Key_Space)  # pause: the release was real
    assert tab.session.pending is None
    assert np.flatnonzero(tab.labels.labels == GOOD).max() == released


# -- 5: roles from the study's roster ------------------------------------------------------
@pytest.fixture
def rostered(labelled_study):
    labelled_study.save_roster(Roster(["alice", "bob"], ["carol"]))
    return labelled_study


def test_names_come_from_the_roster_and_review_follows_the_roles(qtbot, make_annotate, rostered):
    tab = make_annotate("alice")
    assert [tab.name_box.itemText(i) for i in range(tab.name_box.count())] == ["alice", "bob", "carol"]
    tab.set_annotator("mallory")
    assert tab.annotator is None and "not on this study's roster" in tab.message_label.text()
    tab.set_annotator("bob")
    qtbot.keyClick(tab.frame_view, K.Key_0)
    tab.review_box.setChecked(True)  # bob has not finished: no review for him
    assert not tab.review_mode and not tab.review_box.isChecked() and "finish labelling" in tab.message_label.text()
    tab.set_annotator("alice")
    tab.editable_session().labels.set_range(0, tab.ref.n_frames, GOOD)  # alice has finished
    asked = []
    tab.ask = lambda question: asked.append(question) or False
    tab.review_box.setChecked(True)
    assert asked and "ends your blind labelling" in asked[0] and not tab.review_mode
    tab.ask = lambda question: True
    tab.review_box.setChecked(True)
    assert tab.review_mode
    reviews = tab.store.read(tab.ref, "alice").reviews
    assert len(reviews) == 1 and reviews[0]["annotator"] == "alice" and reviews[0]["t"]
    key(tab, K.Key_1)  # a voter does not decide
    assert "only the study's adjudicator" in tab.message_label.text()
    tab.review_box.setChecked(False)
    key(tab, K.Key_0)  # and her votes are closed now
    assert "votes are closed" in tab.message_label.text() and (tab.store.read(tab.ref, "alice").labels == GOOD).all()
    tab.set_annotator("carol")  # the adjudicator goes straight to review and decides
    assert tab.review_mode and tab.workspace.is_adjudicator
    tab.session.go_to(0)
    key(tab, K.Key_1)
    assert tab.store.read(tab.ref, "carol", "adjudicator").labels[0] == GOOD
    assert tab.store.read(tab.ref, "carol", "adjudicator").reviews


def test_a_study_without_a_roster_is_offered_one_holding_its_voters(qtbot, make_annotate, labelled_study):
    tab = make_annotate("alice")
    qtbot.keyClick(tab.frame_view, K.Key_1)
    assert labelled_study.roster() is None
    assert tab.add_to_roster("carol", ADJUDICATOR)
    roster = labelled_study.roster()
    assert roster.annotators == ["alice"] and roster.adjudicators == ["carol"]
    assert not tab.add_to_roster("alice", ADJUDICATOR)
    assert "must not be one of the voters" in tab.message_label.text()
    assert tab.name_box.count() == 2


# -- 6: a new recording is offered, first frame and all --------------------------------------
def test_a_new_recording_shows_its_first_frame_straight_away(qtbot, study, sims):
    tab = AnnotateTab(study, annotator="alice", decoder="thread")
    qtbot.addWidget(tab)
    tab.show()
    assert "no recordings yet" in tab.message_label.text()
    path = study.recordings_dir / sims[0].name
    shutil.copy(sims[0], path)
    tab.recording_added(str(path))
    qtbot.waitUntil(lambda: tab.displayed == 0, timeout=10_000)
    assert tab.recording_box.count() == 1 and "no recordings yet" not in tab.message_label.text()
    assert tab.frame_number.text() == "frame 1" and tab.frame_time.text().startswith("/ 61 ")  # people count from 1
    tab.shutdown()


# -- 7: markers -------------------------------------------------------------------------------
def add_markers(path, markers):
    with h5py.File(path, "a") as f:
        events = f["events"]
        n = events.shape[0]
        events.resize((n + len(markers),))
        for k, (t_s, text) in enumerate(markers):
            row = np.zeros(1, dtype=events.dtype)
            row[0] = (int(t_s * 1e9), b"marker", text.encode())
            events[n + k] = row[0]


def test_markers_show_on_the_timeline_and_plots_and_m_jumps_to_them(qtbot, make_annotate, labelled_study, capsys):
    path = labelled_study.recordings()[0]
    add_markers(path, [(0.5, "kidney in view"), (1.5, "probe slipped")])
    tab = make_annotate()
    assert len(tab.timeline.markers) == 2 and len(tab.plots.marker_lines) == 4
    first, second = tab.timeline.markers
    assert abs(tab.frame_t[first] - 0.5) < 0.04 and abs(tab.frame_t[second] - 1.5) < 0.04
    qtbot.keyClick(tab.frame_view, K.Key_M)
    assert tab.session.cursor == first
    qtbot.keyClick(tab.frame_view, K.Key_M)
    assert tab.session.cursor == second
    from usdemo.cli import main

    assert main(["info", str(path)]) == 0
    out = capsys.readouterr().out
    assert "marker       0.50 s  kidney in view" in out and "marker       1.50 s  probe slipped" in out


# -- 8, 11, 12: the review panel ---------------------------------------------------------------
def test_review_panel_reports_agreement_counts_open_runs_and_keeps_its_width(qtbot, make_annotate, labelled_study):
    tab = make_annotate("alice")
    ref = tab.ref
    n = ref.n_frames
    for name, labels in (("bob", [GOOD] * 20 + [BAD] * (n - 20)), ("dan", [GOOD] * 30 + [BAD] * (n - 30))):
        with tab.store.open(ref, name) as theirs:
            theirs.set_runs([(k, k + 1, v) for k, v in enumerate(labels)])
    # alice labels 0-9 good, 10-24 bad: some rows a majority settles, some are ties (dan/bob only)
    editable = tab.editable_session()
    editable.labels.set_range(0, 10, GOOD)
    editable.labels.set_range(10, 25, BAD)
    tab.set_review_mode(True)
    panel = tab.review_panel
    open_runs = [d for d in tab.review.disagreements if not d.decided and d.merged == -1]
    settled = [d for d in tab.review.disagreements if d.merged != -1]
    assert settled, "the data must hold rows the majority settled"
    assert f"{len(open_runs)} waiting for a decision, {len(settled)} settled by the vote" in panel.summary.text()
    qtbot.waitUntil(lambda: "Gwet's AC1" in panel.agreement.text(), timeout=20_000)  # computed in a worker
    text = panel.agreement.text()
    assert "Gwet's AC1" in text and "Krippendorff's alpha" in text and "agreement beyond chance" in text
    report = tab.review.agreement()
    assert f"{report['gwet_ac1']:.2f}" in text
    reasons = {panel.model.data(panel.model.index(r, 1)) for r in range(panel.model.rowCount())}
    assert "tie" not in reasons and reasons <= {"votes split evenly", "most votes agree", "not enough votes yet"}
    first = panel.model.data(panel.model.index(0, 0))
    assert first.split("–")[0] == str(tab.review.disagreements[0].start + 1)  # 1-based
    QApplication.processEvents()  # the first layout pass
    width = panel.width()
    for row in range(min(panel.model.rowCount(), 3)):
        panel.view.clicked.emit(panel.model.index(row, 0))
        QApplication.processEvents()
        assert panel.width() == width


# -- 10: plots ---------------------------------------------------------------------------------
def test_plots_are_tall_enough_and_share_the_acquire_colours(qtbot, make_annotate):
    from usdemo.gui.acquire.live_plots import LivePlots

    tab = make_annotate()
    QApplication.processEvents()
    assert tab.plots.force.height() >= 100 and tab.plots.pose.height() >= 100
    live = LivePlots()
    for k in range(3):
        colour = tab.plots.curves["ft"][k].opts["pen"].color().name()
        assert colour == FORCE_COLOURS[k] == live.traces["force"].curves[k].opts["pen"].color().name()
    assert tab.plots.force.getAxis("left").labelText == "force (N)"
    assert "tilt" in tab.plots.pose.titleLabel.text and "pitch" in tab.plots.pose.titleLabel.text
    live.deleteLater()
