"""The Annotate tab offscreen: keys, hold-to-label, ranges, blind and review mode, adjudication."""

from __future__ import annotations


import numpy as np
from PySide6.QtCore import QEvent, Qt
from PySide6.QtGui import QKeyEvent
from PySide6.QtWidgets import QApplication

from usdemo.annotate import ABSENT, BAD, GOOD, LabelStore, RecordingRef
from usdemo.gui.annotate.timeline import COLOURS
from usdemo.sim.annotators import simulate_annotators

K = Qt.Key
SHIFT, CTRL = Qt.KeyboardModifier.ShiftModifier, Qt.KeyboardModifier.ControlModifier


def key(tab, k, modifiers=Qt.KeyboardModifier.NoModifier, press=True, repeat=False):
    kind = QEvent.Type.KeyPress if press else QEvent.Type.KeyRelease
    QApplication.sendEvent(tab.frame_view, QKeyEvent(kind, k, modifiers, "", repeat))


def on_disk(tab, name=None, role="annotator") -> np.ndarray:
    """The labels as a fresh reader finds them in the journal (what survives a crash)."""
    return tab.store.read(tab.ref, name or tab.annotator, role).labels


def test_one_and_zero_label_step_on_and_are_on_disk_at_once(qtbot, make_annotate):
    tab = make_annotate()
    assert tab.session.cursor == 0
    qtbot.keyClick(tab.frame_view, K.Key_1)
    qtbot.keyClick(tab.frame_view, K.Key_0)
    qtbot.keyClick(tab.frame_view, K.Key_1, Qt.KeyboardModifier.KeypadModifier)
    assert tab.session.cursor == 3
    assert list(tab.labels.labels[:4]) == [GOOD, BAD, GOOD, ABSENT]
    assert list(on_disk(tab)[:4]) == [GOOD, BAD, GOOD, ABSENT]  # fsynced before the key returned
    qtbot.waitUntil(lambda: tab.displayed == 3)
    assert tab.progress.value() == 3 and "3 / 61" in tab.progress.format()
    qtbot.keyClick(tab.frame_view, K.Key_Left)
    qtbot.keyClick(tab.frame_view, K.Key_Right)
    qtbot.keyClick(tab.frame_view, K.Key_Right)
    assert tab.session.cursor == 4


def test_holding_a_key_while_playing_labels_the_frames_played(qtbot, make_annotate):
    tab = make_annotate()
    tab.session.go_to(5)
    qtbot.keyClick(tab.frame_view, K.Key_Space)
    assert tab.player.playing
    key(tab, K.Key_0)
    for _ in range(3):  # the keyboard's auto-repeat of the held key changes nothing
        key(tab, K.Key_0, press=False, repeat=True)
        key(tab, K.Key_0, repeat=True)
    qtbot.waitUntil(lambda: tab.session.cursor >= 12, timeout=10_000)
    assert tab.session.pending is not None and tab.session.pending[0] == 5
    n_ops = len(tab.labels.ops)
    assert not (tab.labels.labels == BAD).any()  # nothing saved until the key comes up
    key(tab, K.Key_0, press=False)
    qtbot.keyClick(tab.frame_view, K.Key_Space)
    assert not tab.player.playing
    stop = int(np.flatnonzero(tab.labels.labels == BAD).max()) + 1
    assert stop >= 13
    assert (tab.labels.labels[5:stop] == BAD).all() and (tab.labels.labels[:5] == ABSENT).all()
    assert len(tab.labels.ops) == n_ops + 1 and tab.labels.ops[-1]["source"] == "hold"
    qtbot.keyClick(tab.frame_view, K.Key_Z, CTRL)  # the whole run is one action
    assert (tab.labels.labels == ABSENT).all()


def test_auto_repeat_of_a_label_key_labels_one_frame(qtbot, make_annotate):
    tab = make_annotate()
    key(tab, K.Key_1)
    for _ in range(5):
        key(tab, K.Key_1, repeat=True)
    key(tab, K.Key_1, press=False)
    assert tab.labels.counts()["labelled"] == 1 and tab.session.cursor == 1


def test_shift_arrows_select_a_range_that_one_key_labels(qtbot, make_annotate):
    tab = make_annotate()
    tab.session.go_to(10)
    for _ in range(4):
        qtbot.keyClick(tab.frame_view, K.Key_Right, SHIFT)
    assert tab.session.selection == (10, 15)
    assert "11–15" in tab.detail.text()  # people count frames from 1
    n_ops = len(tab.labels.ops)
    qtbot.keyClick(tab.frame_view, K.Key_1)
    assert (tab.labels.labels[10:15] == GOOD).all() and tab.labels.counts()["labelled"] == 5
    assert len(tab.labels.ops) == n_ops + 1 and tab.session.selection is None
    qtbot.keyClick(tab.frame_view, K.Key_Left, SHIFT)
    qtbot.keyClick(tab.frame_view, K.Key_Delete)  # removes the labels of the selection
    assert list(tab.labels.labels[13:15]) == [ABSENT, ABSENT]


def test_u_jumps_to_the_next_unlabelled_frame(qtbot, make_annotate):
    tab = make_annotate()
    tab.editable_session()  # the journal is made at the first label; these are set directly
    tab.labels.set_range(0, 20, GOOD)
    tab.labels.set_range(25, 61, BAD)
    tab.session.go_to(3)
    qtbot.keyClick(tab.frame_view, K.Key_U)
    assert tab.session.cursor == 20
    tab.labels.set_range(20, 25, BAD)
    qtbot.keyClick(tab.frame_view, K.Key_U)
    assert tab.session.cursor == 20 and "every frame is labelled" in tab.message_label.text()


def test_undo_and_redo_keys(qtbot, make_annotate):
    tab = make_annotate()
    for k in (K.Key_1, K.Key_1, K.Key_0):
        qtbot.keyClick(tab.frame_view, k)
    qtbot.keyClick(tab.frame_view, K.Key_Z, CTRL)
    qtbot.keyClick(tab.frame_view, K.Key_Z, CTRL)
    assert list(tab.labels.labels[:3]) == [GOOD, ABSENT, ABSENT] and tab.session.cursor == 1
    qtbot.keyClick(tab.frame_view, K.Key_Z, CTRL | SHIFT)
    assert list(tab.labels.labels[:3]) == [GOOD, GOOD, ABSENT]
    qtbot.keyClick(tab.frame_view, K.Key_Y, CTRL)
    assert list(on_disk(tab)[:3]) == [GOOD, GOOD, BAD]


def test_speed_keys_and_box(qtbot, make_annotate):
    tab = make_annotate()
    qtbot.keyClick(tab.frame_view, K.Key_BracketRight)
    assert tab.player.speed == 2.0 and tab.speed_box.currentData() == 2.0
    qtbot.keyClick(tab.frame_view, K.Key_BracketLeft)
    qtbot.keyClick(tab.frame_view, K.Key_BracketLeft)
    assert tab.player.speed == 0.5
    tab.speed_box.setCurrentIndex(tab.speed_box.findData(4.0))
    assert tab.player.speed == 4.0


def test_timeline_colours_follow_the_labels(qtbot, make_annotate):
    tab = make_annotate()
    tab.session.go_to(30)
    for _ in range(30):
        qtbot.keyClick(tab.frame_view, K.Key_Right, SHIFT)
    qtbot.keyClick(tab.frame_view, K.Key_1)  # frames 30-60 good
    tab.session.go_to(0)
    for _ in range(10):
        qtbot.keyClick(tab.frame_view, K.Key_0)  # frames 0-9 unacceptable
    colours = tab.timeline.lane_colours(0)
    width = len(colours)
    pixel = lambda frame: tuple(colours[int((frame + 0.5) * width / 61)])  # noqa: E731
    assert pixel(5) == COLOURS[BAD] and pixel(20) == COLOURS[ABSENT] and pixel(45) == COLOURS[GOOD]
    assert tab.timeline.lane_titles() == ["alice (you)"]


def test_blind_by_default_and_review_shows_everyone(qtbot, make_annotate, labelled_study):
    first = labelled_study.recordings()[0]
    simulate_annotators(first, n=3, study=labelled_study.root)
    tab = make_annotate()
    assert tab.recording_path == first
    assert tab.timeline.lane_titles() == ["alice (you)"]
    assert tab.detail.text() == "" and tab.review_panel.isHidden()
    qtbot.keyClick(tab.frame_view, K.Key_1)
    tab.review_box.setChecked(True)
    assert tab.review_mode
    titles = tab.timeline.lane_titles()
    assert titles == ["alice (you)", "sim-expert", "sim-novice", "sim-resident", "decisions: alice", "merged"]
    tab.session.go_to(0)
    assert "votes: alice 1 · sim-expert" in tab.detail.text()
    assert "not blind" in tab.message_label.text()  # she had not finished her own labels
    tab.review_box.setChecked(False)
    assert tab.timeline.lane_titles() == ["alice (you)"] and tab.detail.text() == ""


def test_adjudicating_a_disagreement_is_kept_apart_and_merged(qtbot, make_annotate, labelled_study):
    first = labelled_study.recordings()[0]
    simulate_annotators(first, n=3, study=labelled_study.root)
    tab = make_annotate(annotator="chief")
    tab.set_review_mode(True)
    open_runs = [d for d in tab.review.disagreements if not d.decided]
    assert open_runs and tab.review_panel.model.rowCount() == len(tab.review.disagreements)
    run = open_runs[0]
    row = tab.review_panel.model.items.index(run)
    tab.review_panel.view.clicked.emit(tab.review_panel.model.index(row, 0))
    assert tab.session.cursor == run.stop - 1 and (tab.session.selection or (run.start, run.stop)) == (run.start, run.stop)
    decision = BAD if run.merged == GOOD else GOOD
    qtbot.keyClick(tab.frame_view, K.Key_1 if decision == GOOD else K.Key_0)
    decided = on_disk(tab, "chief", role="adjudicator")
    assert (decided[run.start:run.stop] == decision).all() and (decided != ABSENT).sum() == run.stop - run.start
    assert not LabelStore.for_study(labelled_study.root).journal_path(tab.ref.session_id, "chief").exists()  # no votes by chief
    assert (tab.review.merged_labels[run.start:run.stop] == decision).all()
    assert tab.review.disagreements[tab.review.disagreements.index(next(d for d in tab.review.disagreements if d.start == run.start))].decided
    qtbot.keyClick(tab.frame_view, K.Key_U)  # the next open disagreement
    assert tab.review.to_adjudicate[tab.session.cursor] and not tab.review.decided()[tab.session.cursor]
    assert tab.save_merged()
    merged = (LabelStore.for_study(labelled_study.root).folder(tab.ref.session_id) / "merged.csv").read_text().splitlines()
    row = merged[1 + run.start].split(",")
    assert row[1] == str(decision) and row[2] == "adjudicated"


def test_next_unfinished_opens_the_next_recording_at_its_first_gap(qtbot, make_annotate, labelled_study):
    first, second = labelled_study.recordings()
    tab = make_annotate()
    assert tab.recording_path == first
    tab.editable_session().labels.set_range(0, 61, GOOD)
    assert tab.open_next_unfinished() == second and tab.recording_path == second
    tab.editable_session().labels.set_range(0, 7, BAD)
    assert tab.open_next_unfinished() == second  # first is done: the only unfinished one is this
    assert tab.session.cursor == 7 and tab.recording_box.currentText().startswith(second.name)
    tab.labels.set_range(7, 61, BAD)
    assert tab.open_next_unfinished() is None and "every frame of every recording" in tab.message_label.text()
    again = make_annotate(annotator="bob")  # bob has done nothing: his first recording
    assert again.recording_path == first and again.session.cursor == 0


def test_user_errors_are_messages_not_tracebacks(qtbot, make_annotate, labelled_study):
    tab = make_annotate(annotator=None)
    assert tab.session is None and "type your name" in tab.message_label.text()
    qtbot.keyClick(tab.frame_view, K.Key_1)
    assert "type your name" in tab.message_label.text()
    assert not tab.set_annotator("two words")
    assert tab.annotator is None and "not allowed" in tab.message_label.text()
    assert tab.set_annotator("alice") and tab.session is not None
    qtbot.keyClick(tab.frame_view, K.Key_1)
    other = make_annotate(annotator="alice")  # the same person in a second window
    assert other.session is None and "another window" in other.message_label.text()
    bad = labelled_study.recordings_dir / "broken.h5"
    bad.write_bytes(b"not a recording")
    assert not tab.open_recording(bad) and "broken.h5" in tab.message_label.text()
    assert tab.recording_path is not None and tab.recording_path.name != "broken.h5"


def test_the_decoder_process_serves_the_tab(qtbot, make_annotate):
    tab = make_annotate(decoder="process")
    assert tab.cache.wait_for_process(timeout=60), "the decoder process did not start"
    ref = RecordingRef.from_recording(tab.recording_path)
    for _ in range(20):
        qtbot.keyClick(tab.frame_view, K.Key_Right)
    qtbot.waitUntil(lambda: tab.displayed == 20)
    # The prefetch is asked for once the step is painted: let the event loop run.
    qtbot.waitUntil(lambda: tab.cache.has(ref.n_frames - 1), timeout=30_000)  # beyond what the thread decoded first
    assert tab.cache.stats.decoded_in_process > 0
    from usdemo.recording import Recording

    with Recording.open(tab.recording_path) as rec:
        shown = tab.image.image  # B, G, R, 255 from the decoder process: Qt's RGB32
        assert np.array_equal(shown[..., 2::-1], rec.frame(20)) and (shown[..., 3] == 255).all()


def test_a_held_run_is_saved_when_the_tab_is_hidden(qtbot, make_annotate):
    tab = make_annotate()
    tab.player.play()
    key(tab, K.Key_1)
    qtbot.waitUntil(lambda: tab.session.cursor >= 3, timeout=10_000)
    tab.hide()  # another tab of the window: the key's release will never come here
    assert not tab.player.playing and tab.session.pending is None
    assert (on_disk(tab)[: tab.session.cursor + 1] == GOOD).all()


def test_review_mode_picks_up_labels_others_enter_meanwhile(qtbot, make_annotate, labelled_study):
    tab = make_annotate()
    qtbot.keyClick(tab.frame_view, K.Key_1)
    tab.set_review_mode(True)
    assert tab.review.names == ["alice"]
    assert [(d.start, d.stop, d.reason) for d in tab.review.disagreements] == [(0, 1, "too-few-votes")]  # undecided
    store = LabelStore.for_study(labelled_study.root)
    with store.open(tab.ref, "bob") as bob:  # in another window or on another computer
        bob.set_range(0, 1, BAD)
    tab._poll_review()  # what the review timer does every two seconds
    assert tab.review.names == ["alice", "bob"]
    assert [(d.start, d.stop, d.reason) for d in tab.review.disagreements] == [(0, 1, "tie")]
    assert "bob" in tab.timeline.lane_titles()


def test_a_step_repaints_without_laying_out_the_tab_again(qtbot, make_annotate):
    # The frame number and time change at every step; were their sizes free, each step
    # would re-lay out the whole tab before the frame shows.
    from PySide6.QtCore import QObject

    class Layouts(QObject):
        def __init__(self):
            super().__init__()
            self.requests = 0

        def eventFilter(self, obj, event):
            if event.type() == QEvent.Type.LayoutRequest:
                self.requests += 1
            return False

    tab = make_annotate()
    qtbot.waitUntil(lambda: tab.plots.loaded_range() is not None)  # the plots' samples are in
    for frame in (1, 2, 3):  # the first steps settle the window, once (focus, first paints)
        key(tab, K.Key_Right, repeat=frame > 1)
        qtbot.waitUntil(lambda f=frame: tab.displayed == f)
        QApplication.processEvents()
    layouts = Layouts()
    QApplication.instance().installEventFilter(layouts)
    try:
        for frame in range(4, 30):
            key(tab, K.Key_Right, repeat=True)
            qtbot.waitUntil(lambda f=frame: tab.displayed == f)
            QApplication.processEvents()  # each step's events delivered before the next
    finally:
        QApplication.instance().removeEventFilter(layouts)
    assert tab.frame_number.text() == "frame 30" and layouts.requests == 0
