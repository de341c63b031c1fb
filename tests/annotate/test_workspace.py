"""annotate/workspace.py: what the Annotate tab decides, driven without Qt."""

import pytest

from usdemo.annotate import GOOD, BAD, AnnotationWorkspace
from usdemo.annotate.workspace import check_recording
from usdemo.errors import UsdemoError
from usdemo.jobs import run_to_end
from usdemo.sim.record import SimulateConfig, simulate_recording
from usdemo.study import Study


@pytest.fixture
def study(tmp_path):
    study = Study.open(tmp_path / "study")
    for k in (1, 2):
        run_to_end(simulate_recording(study.recordings_dir / f"S0{k}.h5",
                                      SimulateConfig(subject=k, seconds=0.5, size=(32, 24), seed=k)))
    return study


def open_first(ws):
    checked = check_recording(ws.first_recording(), ws.store)
    ws.set_recording(checked)
    checked.recording.close()
    return checked


def test_looking_leaves_no_journal_and_the_first_label_creates_it(study):
    ws = AnnotationWorkspace(study)
    opened = []
    ws.session_opened.connect(opened.append)
    checked = open_first(ws)
    assert ws.set_annotator("ana") == f"ana is labelling {checked.path.name}; every label is saved as you enter it"
    assert not ws.session.labels.writable and not ws.store.journal_path(ws.ref.session_id, "ana", "annotator").exists()
    session = ws.editable_session()
    session.label(GOOD)
    assert ws.store.journal_path(ws.ref.session_id, "ana", "annotator").exists()
    assert opened == [opened[0], session] and ws.own is session
    assert ws.progress_of(checked.path) == (1, ws.ref.n_frames)
    assert ws.next_unfinished() == study.recordings_dir / "S02.h5"  # the next after this one
    ws.close()


def test_review_edits_the_decisions_and_saves_the_merge(study):
    ws = AnnotationWorkspace(study)
    open_first(ws)
    with pytest.raises(UsdemoError, match="pick your name"):
        ws.start_review()
    ws.set_annotator("ana")
    ws.editable_session().label(BAD, advance=False)
    # ana's own vote is in the count here: she may not decide this frame (the store refuses it).
    ws.start_review()
    with pytest.raises(UsdemoError, match="ana voted on frame"):
        ws.editable_session().label(GOOD, advance=False)
    ws.stop_review()
    ws.set_annotator("chief")
    said = ws.start_review()
    assert said.startswith("review mode") and "not blind" in said
    assert ws.session is ws.adjudication and ws.review_mode
    decision = ws.editable_session()
    decision.label(GOOD, advance=False)
    assert ws.labels_changed(decision) and ws.review.decided()[0]
    assert ws.save_merged().startswith("wrote ")
    assert ws.stop_review() == "blind mode: only your own labels are shown" and ws.session is ws.own
    ws.close()
