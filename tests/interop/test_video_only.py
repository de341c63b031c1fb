"""A recording with video only (an imported DICOM cine): read, described, labelled, shown; training refuses it."""

import json
import shutil

import numpy as np
import pytest

from usdemo.cli import main
from usdemo.errors import RecordingError


def test_info_describes_a_video_only_recording(video_only, capsys):
    assert main(["info", str(video_only)]) == 0
    text = capsys.readouterr().out
    assert "no probe pose (imu) or force (ft)" in text
    assert "video filter lz4: needs hdf5plugin" in text and "--portable" in text
    assert main(["info", str(video_only), "--json"]) == 0
    summary = json.loads(capsys.readouterr().out)
    assert list(summary["streams"]) == ["video"]
    assert summary["video_reader"] == {"filter": "lz4", "hdf5_filter_id": 32004, "portable": False,
                                       "needs": summary["video_reader"]["needs"]}


def test_video_only_recording_can_be_labelled(video_only, tmp_path):
    from usdemo.annotate import LabelStore, RecordingRef, open_labels

    path = tmp_path / "cine.h5"
    shutil.copy(video_only, path)
    with open_labels(path, "dana") as labels:
        labels.set_runs([(0, 5, 1)], source="test")
    ref = RecordingRef.from_recording(path)
    names, matrix = LabelStore.for_recording(path).matrix(ref)
    assert names == ["dana"] and matrix[:5, 0].tolist() == [1] * 5 and (matrix[5:, 0] == -1).all()


def test_training_refuses_a_recording_without_pose_and_force(video_only):
    from usdemo.model.data import collect_frames

    with pytest.raises(RecordingError, match=r"has no probe pose \(imu\) and no contact force \(ft\) stream"):
        collect_frames([video_only], labels="auto")


def test_annotate_tab_opens_a_video_only_recording(qtbot, video_only, tmp_path):
    from usdemo.gui.annotate.tab import AnnotateTab
    from usdemo.study import Study

    study = Study.open(tmp_path / "study")
    path = study.recordings_dir / "cine.h5"
    shutil.copy(video_only, path)
    tab = AnnotateTab(study, annotator="dana", decoder="thread")
    qtbot.addWidget(tab)
    tab.resize(1000, 700)
    tab.show()
    try:
        assert tab.open_recording(path)
        qtbot.waitUntil(lambda: tab.displayed == tab._wanted, timeout=10_000)
        assert tab.ref.n_frames == 30
        assert np.asarray(tab.frame_t).shape == (30,)
    finally:
        tab.shutdown()
