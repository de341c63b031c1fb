"""The train / evaluate / ablate / export handlers, through the argparse interface of the issue."""

import argparse
import json
import os
import subprocess
import sys
from pathlib import Path

import cv2
import pytest

from usdemo.cli import _resolve
from usdemo.commands.interop import add_parsers as add_export_parsers
from usdemo.commands.model import add_parsers
from usdemo.errors import ConfigError

TINY = ["--backbone", "small", "--image-size", "32", "--batch-size", "16"]


def usdemo(*argv) -> int:
    parser = argparse.ArgumentParser(prog="usdemo")
    sub = parser.add_subparsers(dest="command")
    add_parsers(sub)
    add_export_parsers(sub)  # `export onnx` lives with the export family
    args = parser.parse_args([str(a) for a in argv])
    return _resolve(args.handler)(args)


@pytest.mark.slow
def test_train_then_evaluate_json(study, tmp_path, capsys):
    run = tmp_path / "run"
    assert usdemo("train", study, "--out", run, "--variant", "net2", "--epochs", "1", "--warm-start-epochs", "1",
                  "--val-subject", "s1", "--lr", "0.01", "--device", "cpu", "--seed", "3", "--branch-lr-scale", "5",
                  *TINY) == 0
    out = capsys.readouterr().out
    assert "validation s1" in out and "best epoch 2" in out
    # the chosen model's pose/force sensitivity, on the validation frames, beside the logit's spread
    assert "pose/force sensitivity: moving (P, F) within 10 deg, 3 N changes the logit by" in out
    assert "its spread across validation frames is" in out
    report = json.loads((run / "report.json").read_text())
    assert report["sensitivity"]["frames"] == 36 and report["sensitivity"]["sensitivity"] >= 0
    assert json.loads((run / "config.json").read_text())["branch_lr_scale"] == 5.0
    assert (run / "best.pt").is_file() and (run / "last.pt").is_file() and (run / "metrics.csv").is_file()
    assert usdemo("evaluate", run / "best.pt", study / "s1.h5", "--json") == 0
    report = json.loads(capsys.readouterr().out)
    assert {"accuracy", "balanced_accuracy", "roc_auc"} <= set(report) and report["n"] == 36
    assert report["variant"] == "net2" and report["leaky"] is False
    assert usdemo("evaluate", run / "best.pt", study) == 0
    assert "were in the training set" in capsys.readouterr().out


def test_resume_through_the_cli(study, tmp_path, capsys):
    run = tmp_path / "run"
    usdemo("train", study, "--out", run, "--epochs", "1", "--warm-start-epochs", "0", *TINY)
    assert usdemo("train", study, "--out", run, "--resume", run / "last.pt", "--epochs", "2") == 0
    assert "joint epoch 2/2" in capsys.readouterr().out
    with pytest.raises(ConfigError, match="--lr cannot change"):
        usdemo("train", study, "--out", run, "--resume", run / "last.pt", "--lr", "0.5")


@pytest.mark.slow
def test_ablate_writes_table_and_chart(study, tmp_path, capsys):
    out = tmp_path / "ablation"
    assert usdemo("ablate", study, "--runs", "2", "--out", out, "--variants", "net1", "net4",
                  "--epochs", "1", "--warm-start-epochs", "1", *TINY) == 0
    printed = capsys.readouterr().out
    assert "| Net4 | S + [P, F] |" in printed and "| image only |" in printed
    summary = json.loads((out / "ablation.json").read_text())
    assert summary["summary"]["net4"]["val_accuracy"]["n"] == 2 and not summary["leaky"]
    assert summary["split"] == "grouped k-fold by subject"
    rows = (out / "ablation.csv").read_text().splitlines()
    assert len(rows) == 1 + 2 * 3
    tested = [r.split(",")[2] for r in rows[1:]]
    chosen_on = [r.split(",")[3] for r in rows[1:]]
    assert len(set(tested)) == 2  # two folds, one test subject each
    assert all(t != v for t, v in zip(tested, chosen_on))  # the checkpoint is chosen on another subject
    image = cv2.imread(str(out / "ablation.png"))
    assert image is not None and image.shape == (540, 960, 3) and image.std() > 10


@pytest.mark.slow
def test_ablate_seeds_pairing_files_and_resume(study, tmp_path, capsys):
    """Two seeds per fold; every model keeps its held-out predictions; a second run reads them back."""
    out = tmp_path / "ablation"
    args = ("ablate", study, "--folds", "3", "--runs", "1", "--seeds", "2", "--out", out, "--variants", "net4",
            "--epochs", "1", "--warm-start-epochs", "1", *TINY)
    assert usdemo(*args) == 0
    first = (out / "ablation.csv").read_text()
    assert len(first.splitlines()) == 1 + 1 * 2 * 2  # folds run x seeds x (image, net4)
    assert sorted(p.parent.name for p in out.glob("run-01/seed-*/*/test_scores.npz")) == ["image", "image", "net4", "net4", "warm-start", "warm-start"]
    with pytest.raises(ConfigError, match="already holds an ablation"):
        usdemo(*args)
    capsys.readouterr()
    assert usdemo(*args, "--resume") == 0
    assert "finished earlier, read back" in capsys.readouterr().out
    assert (out / "ablation.csv").read_text() == first
    with pytest.raises(ConfigError, match="trained with other lr"):
        usdemo(*args, "--resume", "--lr", "0.5")


def test_export_checks_against_onnxruntime(study, tmp_path, capsys):
    pytest.importorskip("onnx")
    pytest.importorskip("onnxruntime")
    run = tmp_path / "run"
    usdemo("train", study, "--out", run, "--epochs", "1", "--warm-start-epochs", "0", "--image-size", "64",
           "--backbone", "small", "--batch-size", "16")
    capsys.readouterr()
    assert usdemo("export", "onnx", run / "best.pt", tmp_path / "model.onnx") == 0
    assert "onnxruntime matches PyTorch" in capsys.readouterr().out
    from usdemo.model.export import export_onnx

    result = export_onnx(run / "best.pt", tmp_path / "again.onnx")
    assert result["max_abs_diff"] < 1e-4


@pytest.mark.slow
def test_usdemo_train_end_to_end(study, tmp_path):
    run = tmp_path / "run"
    env = {**os.environ, "OMP_NUM_THREADS": "1"}
    proc = subprocess.run([sys.executable, "-m", "usdemo", "train", str(study), "--out", str(run), "--epochs", "1",
                           "--warm-start-epochs", "0", *TINY], capture_output=True, text=True, timeout=240,
                          cwd=Path(__file__).parents[2], env=env)
    assert proc.returncode == 0, proc.stderr
    bad = subprocess.run([sys.executable, "-m", "usdemo", "evaluate", str(tmp_path / "missing.pt"), str(study)],
                         capture_output=True, text=True, timeout=120)
    assert bad.returncode == 2 and bad.stderr.count("\n") == 1 and "does not exist" in bad.stderr


def test_train_takes_the_objective_and_the_demo_says_why_guidance_refuses_a_flat_model(study, tmp_path, capsys):
    from usdemo.commands.demo import _guidance
    from usdemo.model.checkpoint import load_checkpoint, save_checkpoint

    run = tmp_path / "run"
    assert usdemo("train", study, "--out", run, "--objective", "move", "--epochs", "1", "--warm-start-epochs", "0",
                  "--val-subject", "s1", "--device", "cpu", "--class-weight", "balanced", "--patience", "3", *TINY) == 0
    saved = json.loads((run / "config.json").read_text())
    assert (saved["objective"], saved["class_weight"], saved["patience"]) == ("move", "balanced", 3)
    ckpt = load_checkpoint(run / "best.pt")
    assert ckpt["architecture"]["objective"] == "move"
    capsys.readouterr()
    # a model whose Q does not depend on (P, F): the demo's guidance stage says so in plain words and goes on
    ckpt["sensitivity"] = {**ckpt["sensitivity"], "sensitivity": 1e-4 * ckpt["sensitivity"]["spread"]}
    save_checkpoint(run / "best.pt", {k: v for k, v in ckpt.items() if k not in ("format", "format_version")})
    _guidance(run / "best.pt", str(study / "s1.h5"), 1)
    out = capsys.readouterr().out
    assert "guidance refuses this model" in out and "barely depends on pose and force" in out
