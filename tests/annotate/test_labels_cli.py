"""``usdemo labels ...`` round trips on a small simulated recording."""

import csv
import json
import re
import shutil

import numpy as np
import pytest

from usdemo.annotate import LabelError, LabelStore, RecordingRef, load_merged_labels, read_label_csv


def _rows(path):
    with open(path, newline="") as f:
        return list(csv.reader(f))


@pytest.fixture
def labelled(recording, usdemo_main):
    rc, out, err = usdemo_main("labels", "simulate", recording, "--annotators", "3", "--seed", "1")
    assert rc == 0, err
    assert len(out.splitlines()) == 3 and out.startswith("sim-expert ")
    return recording


@pytest.mark.slow
def test_simulate_report_merge(recording, usdemo_cli, usdemo_main, tmp_path):
    rc, out, err = usdemo_cli("labels", "simulate", recording, "--annotators", "3", "--seed", "1")
    assert rc == 0, err
    assert len(out.splitlines()) == 3 and out.startswith("sim-expert ")
    labelled = recording
    ref = RecordingRef.from_recording(labelled)
    store = LabelStore.for_recording(labelled)
    assert store.names(ref.session_id) == ["sim-expert", "sim-novice", "sim-resident"]

    rc, out, err = usdemo_cli("labels", "report", labelled, "--json")
    assert rc == 0, err
    rep = json.loads(out)
    for key in ("raw_agreement", "fleiss_kappa", "krippendorff_alpha", "gwet_ac1", "cohen_kappa"):
        assert key in rep
    assert set(rep["cohen_kappa"]) == {"sim-expert/sim-novice", "sim-expert/sim-resident", "sim-novice/sim-resident"}
    assert rep["recordings"][0]["recording"] == str(labelled)
    rc, text, err = usdemo_main("labels", "report", labelled)
    assert rc == 0 and "Fleiss' kappa" in text and "Gwet's AC1" in text

    out_csv = tmp_path / "merged-out.csv"
    rc, out, err = usdemo_cli("labels", "merge", labelled, "--csv", out_csv)
    assert rc == 0, err
    rows = _rows(out_csv)
    assert rows[0] == ["frame_index", "label"] and len(rows) == ref.n_frames + 1
    assert [int(r[0]) for r in rows[1:]] == list(range(ref.n_frames))
    assert {r[1] for r in rows[1:]} <= {"1", "0", "undecided"} and "undecided" in {r[1] for r in rows[1:]}
    merged = load_merged_labels(labelled)
    assert np.array_equal(merged, [{"1": 1, "0": 0}.get(r[1], -1) for r in rows[1:]])

    rc, out, err = usdemo_cli("labels", "merge", labelled, "--method", "dawid-skene", "--min-votes", "1", "--json")
    assert rc == 0, err
    info = json.loads(out)
    assert info["method"] == "dawid-skene" and info["rule"]["min_votes"] == 1
    assert set(info["dawid_skene"]["annotators"]) == {"sim-expert", "sim-novice", "sim-resident"}
    assert info["counts"]["undecided"] == 0
    from usdemo.recording import Recording

    with Recording.open(labelled) as rec:
        truth = rec.sim_truth()["video"]["label"]
    assert np.mean(load_merged_labels(labelled) == truth) > 0.85


def test_export_import_round_trip_and_remerge(labelled, usdemo_cli, usdemo_main, tmp_path):
    a, b = tmp_path / "a.csv", tmp_path / "b.csv"
    assert usdemo_cli("labels", "export", labelled, "--annotator", "sim-novice", "--csv", a)[0] == 0
    rc, out, err = usdemo_cli("labels", "import", labelled, "--annotator", "dana", "--csv", a)
    assert rc == 0 and "one undoable action" in out, err
    assert usdemo_cli("labels", "export", labelled, "--annotator", "dana", "--csv", b)[0] == 0
    assert a.read_bytes() == b.read_bytes()
    rows = _rows(a)
    assert rows[0] == ["frame_index", "label"] and len(rows) - 1 == round(0.7 * 240)  # the novice stops at 70%

    assert usdemo_main("labels", "merge", labelled)[0] == 0
    # Dana now labels the rest of the recording as good: merging again updates the result.
    full = tmp_path / "full.csv"
    full.write_text("frame_index,label\n" + "".join(f"{i},1\n" for i in range(240)))
    assert usdemo_main("labels", "import", labelled, "--annotator", "dana", "--csv", full, "--replace")[0] == 0
    with pytest.warns(UserWarning, match="out of date"):
        load_merged_labels(labelled)
    assert usdemo_main("labels", "merge", labelled, "--annotator", "dana", "--min-votes", "1")[0] == 0
    assert np.all(load_merged_labels(labelled) == 1)


def test_bad_csv_is_refused_whole_with_file_and_line(recording, usdemo_cli, usdemo_main, tmp_path):
    bad = tmp_path / "bad.csv"
    bad.write_text("frame_index,label\n0,1\n1,0\n2,maybe\n3,1\n")
    rc, out, err = usdemo_cli("labels", "import", recording, "--annotator", "eve", "--csv", bad)
    assert rc == 2 and out == ""
    assert err.strip().count("\n") == 0 and f"{bad}:4: label 'maybe' is not 1 or 0" in err
    ref = RecordingRef.from_recording(recording)
    assert not LabelStore.for_recording(recording).journal_path(ref.session_id, "eve").exists()
    rc, _, err = usdemo_main("labels", "import", recording, "--annotator", "../eve", "--csv", bad)
    assert rc == 2 and "not allowed" in err


@pytest.mark.parametrize(
    "text,message",
    [
        ("frame,label\n0,1\n", ":1: the header must name the columns frame_index and label"),
        ("frame_index,label\n0,1\n0,0\n", ":3: frame 0 already appears on line 2"),
        ("frame_index,label\n240,1\n", ":2: frame_index 240 is outside the recording's frames 0..239"),
        ("frame_index,label\nx,1\n", ":2: frame_index 'x' is not a whole number"),
        ("frame_index,label\n1\n", ":2: expected 2 columns, found 1"),
        ("frame_index,label\n5,undecided\n", ":2: label 'undecided' is not 1 or 0 (a merged file's undecided frames"),
        ("", " is empty"),
    ],
)
def test_bad_csv_rows(tmp_path, text, message):
    bad = tmp_path / "bad.csv"
    bad.write_text(text)
    with pytest.raises(LabelError, match=re.escape(message)) as info:
        read_label_csv(bad, 240)
    assert f"{bad}{message}" in str(info.value) and "\n" not in str(info.value)


def test_csv_reader_accepts_spreadsheet_habits(tmp_path):
    good = tmp_path / "good.csv"
    good.write_bytes("\ufeffLabel , Frame_Index,comment\n1, 3 ,ok\n0.0,4,\n\n".encode("utf-8"))
    labels = read_label_csv(good, 6)
    assert list(labels) == [-1, -1, -1, 1, 0, -1]


def test_adjudicator_and_errors(labelled, usdemo_main, tmp_path):
    rc, out, _ = usdemo_main("labels", "merge", labelled, "--json")
    assert json.loads(out)["counts"]["by_source"]["tie"] > 0  # the novice stopped early: 1-1 ties remain
    decisions = tmp_path / "chief.csv"
    undecided = np.flatnonzero(load_merged_labels(labelled) == -1)
    assert undecided.size
    decisions.write_text("frame_index,label\n" + "".join(f"{i},1\n" for i in undecided))
    assert usdemo_main("labels", "import", labelled, "--annotator", "chief", "--as-adjudicator", "--csv", decisions)[0] == 0
    rc, out, err = usdemo_main("labels", "merge", labelled, "--json")
    info = json.loads(out)
    assert info["counts"]["by_source"]["adjudicated"] == undecided.size and info["counts"]["undecided"] == 0
    assert [d["name"] for d in info["adjudicators"]] == ["chief"]
    assert np.all(load_merged_labels(labelled)[undecided] == 1)
    rc, out, _ = usdemo_main("labels", "merge", labelled)  # the summary names who decided
    assert f"{undecided.size} frames decided by chief" in out

    rc, _, err = usdemo_main("labels", "simulate", labelled)
    assert rc == 2 and "already labelled it" in err
    rc, _, err = usdemo_main("labels", "export", labelled, "--annotator", "nobody", "--csv", tmp_path / "x.csv")
    assert rc == 2 and "no labels by annotator 'nobody'" in err
    other = tmp_path / "second.h5"
    shutil.copy(labelled, other)
    rc, _, err = usdemo_main("labels", "merge", labelled, other, "--csv", tmp_path / "m.csv")
    assert rc == 2 and "{stem}" in err


def test_simulate_needs_a_simulated_recording(tmp_path, usdemo_main, make_recording):
    real = make_recording(tmp_path / "real.h5", n_frames=30, truth=False)
    rc, _, err = usdemo_main("labels", "simulate", real)
    assert rc == 2 and "no simulated frame truth" in err
    rc, _, err = usdemo_main("labels", "report", real)
    assert rc == 2 and "at least two annotators" in err


def test_study_folder_and_two_recordings(tmp_path, usdemo_main, make_recording):
    study = tmp_path / "study"
    recs = [make_recording(tmp_path / f"r{k}.h5", n_frames=60, seed=k) for k in range(2)]
    for rec in recs:
        assert usdemo_main("labels", "simulate", rec, "--study", study)[0] == 0
    rc, out, err = usdemo_main("labels", "report", *recs, "--study", study, "--json")
    assert rc == 0, err
    rep = json.loads(out)
    assert rep["n_frames"] == 120 and len(rep["recordings"]) == 2
    rc, out, err = usdemo_main("labels", "merge", *recs, "--study", study, "--method", "dawid-skene", "--csv", tmp_path / "m-{stem}.csv")
    assert rc == 0, err
    assert (tmp_path / "m-r0.csv").exists() and (tmp_path / "m-r1.csv").exists()
    assert not (tmp_path / "labels").exists()  # everything went to the study folder
    assert load_merged_labels(recs[1], study=study).size == 60
