"""Range edits, undo/redo (also across sessions), events, and the annotation session."""

import numpy as np
import pytest

from usdemo.annotate import ABSENT, AnnotationSession, LabelError, LabelHistory, runs_of


def test_ranges_undo_redo(store, ref):
    with store.open(ref, "alice") as labels:
        assert labels.set_range(10, 20, 1) == 1
        assert labels.set_range(15, 30, 0) == 2
        after = labels.labels.copy()
        assert np.all(after[10:15] == 1) and np.all(after[15:30] == 0) and after[30] == ABSENT
        assert labels.undo() == (15, 30)
        assert np.all(labels.labels[10:20] == 1) and np.all(labels.labels[20:30] == ABSENT)
        assert labels.redo() == (15, 30)
        assert np.array_equal(labels.labels, after)
        labels.undo()
        labels.undo()
        assert np.all(labels.labels == ABSENT)
        assert labels.undo() is None and not labels.can_undo
        labels.redo()
        assert labels.can_redo
        labels.clear_range(12, 14)
        assert not labels.can_redo  # a new action drops the undone branch
        assert list(labels.labels[10:21]) == [1, 1, -1, -1, 1, 1, 1, 1, 1, 1, -1]


def test_a_change_that_changes_nothing_is_not_written(store, ref):
    with store.open(ref, "alice") as labels:
        labels.set_range(0, 5, 1)
        assert labels.set_range(1, 3, 1) is None
        assert labels.clear_range(50, 60) is None
        assert len(labels.ops) == 1


def test_history_survives_reopening(store, ref):
    with store.open(ref, "alice") as labels:
        labels.set_range(0, 10, 1)
        labels.set_range(5, 10, 0)
        labels.set_range(50, 60, 1)
        labels.undo()
    with store.open(ref, "alice") as labels:
        assert labels.counts() == {"good": 5, "bad": 5, "labelled": 10, "total": 200}
        assert labels.can_redo
        assert labels.redo() == (50, 60)
        labels.undo()
        assert labels.undo() == (5, 10)  # Ctrl+Z reaches back into the previous session
        assert np.all(labels.labels[0:10] == 1)


def test_batch_is_one_action(store, ref):
    with store.open(ref, "alice") as labels:
        labels.set_range(0, 4, 0)
        op = labels.set_runs([(0, 2, 1), (2, 4, -1), (8, 9, 0)], source="import:x.csv")
        assert list(labels.labels[:10]) == [1, 1, -1, -1, -1, -1, -1, -1, 0, -1]
        assert labels.ops[-1]["runs"] == [[0, 2, 1], [2, 4, None], [8, 9, 0]] and labels.ops[-1]["source"] == "import:x.csv"
        assert labels.undo() == (0, 9)
        assert list(labels.labels[:10]) == [0, 0, 0, 0, -1, -1, -1, -1, -1, -1]
        assert op == 2


@pytest.mark.parametrize("start,stop,value", [(-1, 3, 1), (5, 5, 1), (190, 201, 0), (0, 3, 2), (0, 3, -1)])
def test_bad_ranges_are_refused(store, ref, start, stop, value):
    with store.open(ref, "alice") as labels:
        with pytest.raises(LabelError, match=r"(is not 1 \(good\) or 0|not a non-empty range inside the recording)"):
            labels.set_range(start, stop, value)
        assert len(labels.ops) == 0


def test_change_events(store, ref):
    seen = []
    with store.open(ref, "alice") as labels:
        labels.on_change.connect(lambda a, b: seen.append((a, b)))
        labels.set_range(3, 7, 1)
        labels.set_range(3, 7, 1)
        labels.undo()
        labels.redo()
    assert seen == [(3, 7), (3, 7), (3, 7)]


def test_runs_of():
    lab = np.array([-1, 1, 1, 0, -1, -1, 0, 0], np.int8)
    assert runs_of(lab) == [(1, 3, 1), (3, 4, 0), (6, 8, 0)]
    assert runs_of(lab, keep_absent=True)[0] == (0, 1, -1)
    assert runs_of(np.array([], np.int8)) == []


def test_history_replay_rejects_out_of_order_undo():
    history = LabelHistory(10)
    history.replay({"op": 1, "kind": "set", "start": 0, "stop": 2, "value": 1})
    with pytest.raises(ValueError, match="top is 1"):
        history.replay({"op": 2, "kind": "undo", "target": 5})
    with pytest.raises(ValueError, match="top is None"):
        history.replay({"op": 2, "kind": "redo", "target": 1})


# -- the session the Annotate tab drives -------------------------------------------------

def test_keys_label_and_advance_and_select_ranges(store, ref):
    with store.open(ref, "alice") as labels:
        s = AnnotationSession(labels)
        moves = []
        s.cursor_changed.connect(moves.append)
        s.label(1)
        s.label(0)
        assert list(labels.labels[:3]) == [1, 0, -1] and s.cursor == 2
        s.step(3, extend=True)  # Shift+Right x3
        assert s.selection == (2, 6)
        s.label(1)  # the range in one action, the cursor stays
        assert list(labels.labels[:7]) == [1, 0, 1, 1, 1, 1, -1] and s.selection is None and s.cursor == 5
        s.go_to(4)
        s.step(-2, extend=True)
        assert s.selection == (2, 5)
        s.clear()
        assert list(labels.labels[:6]) == [1, 0, -1, -1, -1, 1]
        assert s.undo() == (2, 5) and s.cursor == 2
        s.go_to(-10)
        assert s.cursor == 0
        s.go_to(10**6)
        assert s.cursor == ref.n_frames - 1
        assert moves == [1, 2, 5, 4, 2, 0, 199]


def test_next_unlabelled_wraps(store, ref):
    with store.open(ref, "alice") as labels:
        s = AnnotationSession(labels)
        labels.set_range(0, 150, 1)
        s.go_to(100)
        assert s.jump_to_next_unlabelled() == 150 and s.cursor == 150
        labels.set_range(150, 200, 0)
        labels.clear_range(20, 21)
        assert s.next_unlabelled() == 20
        labels.set_range(20, 21, 0)
        assert s.next_unlabelled() is None
        assert s.progress() == (200, 200)


def test_holding_a_key_while_playing_labels_the_run_as_one_action(store, ref):
    with store.open(ref, "alice") as labels:
        s = AnnotationSession(labels, cursor=10)
        pending = []
        s.pending_changed.connect(pending.append)
        s.begin_hold(0)
        for _ in range(5):
            s.step(1)  # playback advancing
        assert s.pending == (10, 16, 0)
        assert np.all(labels.labels == ABSENT)  # nothing saved until the key is released
        assert s.end_hold() == 1
        assert np.all(labels.labels[10:16] == 0) and labels.labels[16] == ABSENT
        assert labels.ops[-1]["source"] == "hold"
        assert pending[0] == (10, 11, 0) and pending[-1] is None
        assert s.undo() == (10, 16)
        assert s.end_hold() is None
