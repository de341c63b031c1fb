"""The journal file: header checks, torn and damaged lines, locking, names."""

import json

import numpy as np
import pytest

from usdemo.annotate import JournalWarning, LabelError, RecordingRef, read_journal, validate_name
from usdemo.errors import UsdemoError


def test_journal_lines_carry_the_audit_trail(store, ref):
    with store.open(ref, "alice") as labels:
        labels.set_range(0, 10, 1)
        labels.clear_range(2, 4)
        labels.undo()
        labels.redo()
    lines = store.journal_path(ref.session_id, "alice").read_text().splitlines()
    header = json.loads(lines[0])
    assert header["session_id"] == ref.session_id and header["n_frames"] == ref.n_frames and header["annotator"] == "alice"
    ops = [json.loads(line) for line in lines[1:]]
    assert [o["op"] for o in ops] == [1, 2, 3, 4]
    assert [o["kind"] for o in ops] == ["set", "clear", "undo", "redo"]
    assert ops[0] | {"t": None} == {"op": 1, "t": None, "annotator": "alice", "kind": "set", "start": 0, "stop": 10, "value": 1}
    assert ops[2]["target"] == 2 and ops[3]["target"] == 2
    assert all(o["t"].endswith("Z") for o in ops)


def test_wrong_recording_or_frame_count_is_refused(store, ref):
    store.open(ref, "alice").close()
    with pytest.raises(LabelError, match="written for 200 frames but the recording has 150"):
        store.open(RecordingRef(ref.session_id, 150), "alice")
    path = store.journal_path(ref.session_id, "alice")
    other = store.journal_path("0000aaaa-1111-4222-8333-444455556666", "alice")
    other.parent.mkdir(parents=True)
    other.write_bytes(path.read_bytes())
    with pytest.raises(LabelError, match="wrong folder"):
        store.read(RecordingRef("0000aaaa-1111-4222-8333-444455556666", 200), "alice")


def test_torn_last_line_is_ignored_when_reading_and_repaired_when_writing(store, ref):
    with store.open(ref, "alice") as labels:
        labels.set_range(0, 5, 1)
        labels.set_range(5, 9, 0)
    path = store.journal_path(ref.session_id, "alice")
    good = path.read_bytes()
    path.write_bytes(good + b'{"op":3,"t":"2024-01-01T00:00:00.000Z","annotator":"alice","kind":"set","sta')
    with pytest.warns(JournalWarning, match="incomplete last line"):
        _, ops = read_journal(path)
    assert len(ops) == 2
    with pytest.warns(JournalWarning, match="moved to alice.jsonl.torn-"):
        labels = store.open(ref, "alice")
    with labels:
        assert np.array_equal(labels.labels[:10], [1, 1, 1, 1, 1, 0, 0, 0, 0, -1])
        assert path.read_bytes() == good
        labels.set_range(9, 10, 1)
    assert len(list(path.parent.glob("alice.jsonl.torn-*"))) == 1
    assert store.read(ref, "alice").labels[9] == 1


def test_a_complete_last_line_without_its_newline_is_kept(store, ref):
    with store.open(ref, "alice") as labels:
        labels.set_range(0, 5, 1)
        labels.set_range(5, 9, 0)
    path = store.journal_path(ref.session_id, "alice")
    path.write_bytes(path.read_bytes()[:-1])
    assert store.read(ref, "alice").labels[6] == 0
    with store.open(ref, "alice") as labels:
        labels.set_range(9, 12, 1)
    assert store.read(ref, "alice").counts()["labelled"] == 12
    assert path.read_bytes().endswith(b"}\n")


def test_zero_filled_tail_from_a_crash_is_dropped_silently(store, ref):
    with store.open(ref, "alice") as labels:
        labels.set_range(0, 5, 1)
    path = store.journal_path(ref.session_id, "alice")
    path.write_bytes(path.read_bytes() + b"\0" * 64)
    with store.open(ref, "alice") as labels:
        assert labels.counts()["labelled"] == 5


def test_damage_in_the_middle_is_reported_with_its_line(store, ref):
    with store.open(ref, "alice") as labels:
        for i in range(4):
            labels.set_range(i, i + 1, 1)
    path = store.journal_path(ref.session_id, "alice")
    lines = path.read_bytes().split(b"\n")
    lines[2] = b'{"op": 2, garbage'
    path.write_bytes(b"\n".join(lines))
    with pytest.raises(LabelError, match=r"alice.jsonl:3: damaged label journal line \(not valid JSON\)"):
        store.read(ref, "alice")
    del lines[2]
    path.write_bytes(b"\n".join(lines))
    with pytest.raises(LabelError, match="op id 3 where 2 was expected"):
        store.read(ref, "alice")


def test_undo_that_does_not_replay_is_reported(store, ref):
    with store.open(ref, "alice") as labels:
        labels.set_range(0, 3, 1)
        labels.undo()
    path = store.journal_path(ref.session_id, "alice")
    path.write_text(path.read_text().replace('"target":1', '"target":7'))
    with pytest.raises(LabelError, match=r"alice.jsonl:3: label journal op does not replay"):
        store.read(ref, "alice")


def test_not_a_journal(store, ref, tmp_path):
    path = store.journal_path(ref.session_id, "alice")
    path.parent.mkdir(parents=True)
    path.write_text("frame_index,label\n0,1\n")
    with pytest.raises(LabelError, match="not a usdemo label journal"):
        store.read(ref, "alice")


def test_one_writer_at_a_time(store, ref):
    with store.open(ref, "alice"):
        with pytest.raises(LabelError, match="open for labelling in another window or process"):
            store.open(ref, "alice")
        # Reading while someone labels is fine (merge, report).
        assert store.read(ref, "alice").counts()["labelled"] == 0
    store.open(ref, "alice").close()


@pytest.mark.parametrize("name", ["alice", "Dr.Smith", "r2-b_3", "Ærø"])
def test_good_names(name):
    assert validate_name(name) == name


@pytest.mark.parametrize("name", ["", "../x", "a/b", "a\\b", ".hidden", "a b", "merged", "CON", "x" * 65, "ends.", "_x", "a:b"])
def test_bad_names(name):
    with pytest.raises(UsdemoError, match="not allowed|reserved"):
        validate_name(name)


def test_read_only_labels_refuse_changes_and_unknown_annotator(store, ref):
    store.open(ref, "alice").close()
    labels = store.read(ref, "alice")
    with pytest.raises(LabelError, match="read-only"):
        labels.set_range(0, 1, 1)
    with pytest.raises(LabelError, match=r"no labels by annotator 'bob'.*labelled by: alice"):
        store.read(ref, "bob")


def test_a_failed_write_leaves_no_partial_line(store, ref, monkeypatch):
    import errno
    import os

    import usdemo.annotate.journal as journal

    with store.open(ref, "alice") as labels:
        labels.set_range(0, 5, 1)
        real = journal._write_all

        def disk_full(fd, data):
            os.write(fd, data[: len(data) // 2])
            raise OSError(errno.ENOSPC, "No space left on device")

        monkeypatch.setattr(journal, "_write_all", disk_full)
        with pytest.raises(LabelError, match="cannot save the label .*No space left on device"):
            labels.set_range(5, 10, 0)
        assert labels.counts()["labelled"] == 5 and len(labels.ops) == 1
        monkeypatch.setattr(journal, "_write_all", real)
        labels.set_range(5, 10, 0)
    assert store.read(ref, "alice").counts() == {"good": 5, "bad": 5, "labelled": 10, "total": 200}


def test_no_decision_by_someone_whose_own_vote_is_in_the_count(store, ref):
    from usdemo.annotate.journal import LabelError

    with store.open(ref, "cy") as votes:
        votes.set_range(22, 40, 0)  # cy voted 0 on frames 23-40 (from 1)
    decisions = store.open(ref, "cy", "adjudicator")
    try:
        with pytest.raises(LabelError, match="cy voted on frames 23-40 as an annotator"):
            decisions.set_range(20, 45, 1)
        assert decisions.set_range(45, 50, 1) is not None  # where she did not vote, she may decide
        assert decisions.clear_range(45, 50) is not None
    finally:
        decisions.close()
    chief = store.open(ref, "chief", "adjudicator")
    try:
        assert chief.set_range(22, 40, 1) is not None  # someone with no vote there decides
    finally:
        chief.close()
