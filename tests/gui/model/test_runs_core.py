"""The Model tab's core without Qt: label status, runs, comparison, the training clock, errors, guide replay."""

import json
import math
from pathlib import Path

import numpy as np
import pytest

from usdemo.errors import ConfigError
from usdemo.jobs import Progress, run_to_end
from usdemo.model import runs as core


def test_recording_statuses_say_where_labels_come_from(study):
    statuses = {s.path.name: s for s in core.recording_statuses(study)}
    ext = statuses["EXT-01_import.h5"]
    assert not ext.usable and ext.source == "none" and "left out" in ext.describe()
    sim = statuses["SIM-01_scan.h5"]
    assert sim.usable and sim.source == "merged" and sim.annotators == 3
    assert sim.good + sim.bad + sim.undecided == sim.n_frames
    assert list(core.by_subject(list(statuses.values()))) == ["EXT-01", "SIM-01", "SIM-02", "SIM-03"]
    data = core.training_data(list(statuses.values()), "subject")
    assert sorted(p.rsplit("/", 1)[-1] for p in data) == ["SIM-01_scan.h5", "SIM-02_scan.h5", "SIM-03_scan.h5"]


def test_training_data_errors_say_what_to_do(study):
    statuses = core.recording_statuses(study)
    with pytest.raises(ConfigError, match="no labelled recordings"):
        core.training_data([s for s in statuses if not s.usable], "subject")
    one = [s for s in statuses if s.subject == "SIM-01"]
    with pytest.raises(ConfigError, match="one subject"):
        core.training_data(one, "kfold")


def test_runs_table_comparison_and_new_folder(study):
    runs = core.list_runs(study.runs_dir)
    assert [r.name for r in runs] == ["tiny"]
    run = runs[0]
    assert run.finished and run.settings()["validation"] == "SIM-03" and len(run.history) == 2
    assert run.best()["accuracy"] == pytest.approx(run.report["accuracy"])
    rows = {r[0]: r for r in core.compare_runs(run, run)}
    assert rows["variant"][3] == "" and rows["val accuracy"][3] == "+0.000"
    assert core.latest_run(study.runs_dir).name == "tiny"
    fresh = core.new_run_dir(study.runs_dir, "net4")
    assert not fresh.exists() and fresh.parent == study.runs_dir


def test_training_clock_fraction_eta_and_rate():
    t = [100.0]
    clock = core.TrainingClock(total_epochs=2, batch_size=10, now=lambda: t[0])
    clock.update(Progress("step", "joint", 1, 2, 1, 10))
    t[0] = 101.0
    clock.update(Progress("step", "joint", 1, 2, 5, 10))
    assert clock.samples_per_s == pytest.approx(40.0)  # 4 steps of 10 samples in 1 s
    assert clock.fraction == pytest.approx(0.25)
    assert clock.eta_s == pytest.approx(3.0)  # 1 s for a quarter
    clock.update(Progress("epoch", "joint", 1, 2))
    assert clock.fraction == 0.5 and "50%" in clock.describe()


def test_out_of_memory_becomes_a_line_that_says_what_to_do(study, monkeypatch):
    import usdemo.model.train as train

    def fit(cfg, stop=None):
        raise RuntimeError("CUDA out of memory. Tried to allocate 2.00 GiB")
        yield  # a generator, as fit is

    monkeypatch.setattr(train, "fit", fit)
    from phantom_study import tiny_config

    with pytest.raises(ConfigError, match="out of memory .* lower the batch size"):
        run_to_end(core.train_job(tiny_config(study, study.runs_dir / "x")))


def test_evaluation_keeps_report_and_roc(study):
    rec = str(study.recordings_dir / "SIM-03_scan.h5")
    report = run_to_end(core.evaluation_job(study.runs_dir / "tiny", [rec]))
    kept = json.loads(Path(report["path"]).read_text())
    assert kept["n"] == report["n"] > 0 and kept["evaluated"] == ["SIM-03_scan.h5"]
    assert len(kept["roc"]["fpr"]) == len(kept["roc"]["tpr"]) >= 2
    assert "scores" not in kept and core.read_run(study.runs_dir / "tiny").evaluations()


def test_replay_decision_is_the_cli_decision_in_any_order(study):
    from usdemo.guide.decision import load_guide
    from usdemo.guide.jobs import guide_recording
    from usdemo.guide.replay import RecordingGuide, decision_view

    ckpt, rec = study.runs_dir / "tiny" / "best.pt", study.recordings_dir / "SIM-01_scan.h5"
    replay = RecordingGuide.load(ckpt, rec, "cem", n=60, seed=3, study=study.root)
    later, first = replay.decide(20), replay.decide(4)  # visited out of order
    for frame, d in ((4, first), (20, later)):
        cli = run_to_end(guide_recording(load_guide(ckpt, "cem", 60, None, 3), rec, str(frame))).decisions[0]
        assert d.to_dict(True)["proposed"] == cli.to_dict(True)["proposed"]
        assert d.to_dict(True)["candidates"] == cli.to_dict(True)["candidates"]
    v = decision_view(first)
    assert v["force_names"][0] == "Fz" and v["force_current"][0] == pytest.approx(first.current.wrench[2])
    assert v["n"] == 60 and v["offsets_deg"].shape == (60, 3) and 0 <= v["best"] < 60
    assert math.isclose(np.linalg.norm(v["offsets_deg"][v["best"]]), v["turn_deg"], abs_tol=1e-6) or not v["accepted"]
    frames, q = run_to_end(replay.q_along(step=5))
    assert len(frames) == len(q) and np.isfinite(q).sum() >= len(q) - 2
    replay.close()


def test_kfold_tests_each_subject_once_and_chooses_checkpoints_on_others(study):
    from phantom_study import tiny_config

    cfg = tiny_config(study, study.runs_dir / "folds").replace(epochs=1, warm_start_epochs=0, max_steps=1,
                                                               val_subject=None)
    results = run_to_end(core.kfold_job(cfg, folds=3))
    tested = [r.split["test_subjects"] for r in results]
    assert sorted(sum(tested, [])) == ["SIM-01", "SIM-02", "SIM-03"]
    for r in results:
        assert not set(r.split["val_subjects"]) & set(r.split["test_subjects"])
    runs = [r for r in core.list_runs(study.runs_dir) if r.name.startswith("folds/")]
    assert len(runs) == 3 and all(r.test()["accuracy"] is not None for r in runs)
