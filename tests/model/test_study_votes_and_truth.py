"""Splits with a validation part of the training subjects, the causal force reference,
truth-based evaluation, and a simulated study that `usdemo train` accepts."""

import json

import numpy as np
import pytest

from usdemo.model import TrainConfig
from usdemo.model.data import force_reference
from usdemo.model.splits import kfold_with_validation, subject_split
from usdemo.jobs import run_to_end

SUBJECTS = np.array([f"S{k:02d}" for k in range(10) for _ in range(4)], dtype=object)


def test_kfold_sets_validation_subjects_aside_from_the_training_side():
    folds = kfold_with_validation(SUBJECTS, 5, seed=1)
    tested = [s for f in folds for s in f.test_subjects]
    assert sorted(tested) == sorted(set(SUBJECTS.tolist()))  # every subject is tested once
    for f in folds:
        train = set(SUBJECTS[f.train].tolist())
        assert not train & set(f.val_subjects) and not train & set(f.test_subjects)
        assert not set(f.val_subjects) & set(f.test_subjects) and len(f.val_subjects) >= 1
        assert len(f.train) + len(f.val) + len(f.test) == len(SUBJECTS)


def test_subject_split_refuses_overlaps():
    from usdemo.errors import ConfigError

    with pytest.raises(ConfigError, match="both validation and test"):
        subject_split(SUBJECTS, "S01", "S01,S02")
    with pytest.raises(ConfigError, match="not in the data"):
        subject_split(SUBJECTS, "S01", "nobody")


def test_force_reference_reads_only_the_first_seconds():
    t = np.arange(0, 60.0, 0.1)
    fz = np.where(t < 2.0, 0.0, 6.0)
    fz[(t >= 3.0) & (t < 5.0)] = 8.0  # settles at 8 N one second after first stable contact
    t_ns = (t * 1e9).astype(np.int64)
    ref = force_reference(t_ns, fz)
    assert ref == pytest.approx(8.0)
    later = fz.copy()
    later[t > 10.0] = 30.0  # what happens later in the session cannot change it
    assert force_reference(t_ns, later) == ref
    assert np.isnan(force_reference(t_ns, np.zeros_like(fz)))


def test_force_reference_model_is_saved_and_used_at_evaluation(tiny_config, study, tmp_path):
    from usdemo.model import evaluate, fit
    from usdemo.model.checkpoint import load_checkpoint

    cfg = tiny_config.replace(force_reference=True, variant="net2")
    result = run_to_end(fit(cfg))
    ckpt = load_checkpoint(result.best)
    assert ckpt["config"]["force_reference"] is True and len(ckpt["normalization"]["wrench_mean"]) == 7
    out = run_to_end(evaluate(result.best, [str(study)]))
    assert out["n"] > 0 and 0.0 <= out["balanced_accuracy"] <= 1.0


def test_simulated_study_trains_with_the_annotators_votes_and_is_scored_against_the_truth(tmp_path, capsys):
    from usdemo.cli import main

    root = tmp_path / "study"
    assert main(["simulate-study", str(root), "--subjects", "3", "--seconds", "4", "--size", "64x64",
                 "--video-fps", "5", "--seed", "2"]) == 0
    printed = capsys.readouterr().out
    assert "SIM-03" in printed and "train with `usdemo train" in printed
    recordings = sorted((root / "recordings").glob("*.h5"))
    assert len(recordings) == 3
    from usdemo.recording import Recording

    with Recording.open(recordings[0]) as rec:
        assert len(rec.attrs["phantom_version"]) == 12
    run = tmp_path / "run"
    assert main(["train", str(root), "--out", str(run), "--backbone", "small", "--image-size", "32", "--epochs", "1",
                 "--warm-start-epochs", "1", "--batch-size", "8", "--device", "cpu"]) == 0
    report = json.loads((run / "report.json").read_text())
    assert "vs_truth" in report and "force_only_bad" in report
    config = json.loads((run / "config.json").read_text())
    assert config["labels"] == "auto"
    from usdemo.model import collect_frames

    frames = collect_frames([str(root)])
    assert {s.label_source for s in frames.sources} == {"merged"}  # the votes train by default
    assert np.all(frames.truth >= 0) and np.isfinite([s.reference_n for s in frames.sources]).all()


def test_a_small_model_learns_to_tell_an_unseen_subject(tiny_config):
    """Checkpoint chosen on a validation subject, then scored once on a held-out subject."""
    from usdemo.model import fit

    cfg = tiny_config.replace(variant="net4", epochs=3, warm_start_epochs=3, lr=0.01, seed=1,
                              val_subject="s2", test_subjects="s3")
    result = run_to_end(fit(cfg))
    assert result.split["test_subjects"] == ["s3"] and result.split["val_subjects"] == ["s2"]
    assert result.test_report["n"] > 30
    assert result.test_report["balanced_accuracy"] >= 0.75
