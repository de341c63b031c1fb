"""bench/one_training.py at its CI size: one `usdemo train` timed, its JSON names the commit, the options and the result."""

import json
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]


@pytest.mark.slow
def test_one_training_writes_its_time_and_what_it_trained(tmp_path, capsys):
    sys.path.insert(0, str(ROOT / "bench"))
    import one_training

    out = tmp_path / "t.json"
    assert one_training.main(["--quick", "--cache", str(tmp_path / "cache"), "--json", str(out), "--select", "ranking"]) == 0
    doc = json.loads(out.read_text())
    assert doc["quick"] and doc["commit"] and doc["study"]["recordings"] == 3 and doc["study"]["validation"] == "SIM-03"
    assert doc["train_options"] == ["--epochs", "1", "--warm-start-epochs", "1", "--image-size", "32", "--select", "ranking"]
    assert doc["config"]["select"] == "ranking" and doc["config"]["backbone"] == "small" and doc["config"]["epochs"] == 1
    assert doc["seconds"] > 0 and doc["met"] == (doc["seconds"] <= 600) and "one training:" in capsys.readouterr().out


def test_quick_refuses_the_published_file():
    sys.path.insert(0, str(ROOT / "bench"))
    import one_training

    with pytest.raises(SystemExit, match="--quick writes smoke figures"):
        one_training.main(["--quick"])


def test_the_performance_page_says_the_training_time_against_its_target(tmp_path):
    sys.path.insert(0, str(ROOT / "bench"))
    import perf_report

    report = {"study": {"recordings": 24, "seconds": 30.0, "video_fps": 6.0, "validation": "SIM-24"},
              "config": {"backbone": "small", "image_size": 32, "warm_start_epochs": 3, "epochs": 8, "select": "ranking"},
              "machine": {"cpus": 2, "load_before": [1.0], "load_after": [2.0]}, "command": "usdemo train ...",
              "commit": "abcdef0123", "seconds": 660.0, "target_s": 600.0, "met": False, "best_epoch": "joint epoch 5",
              "validation": {"val_balanced_accuracy": 0.71, "val_ranking": 0.7}}
    text = "\n".join(perf_report.training_section(report))
    assert "11.0 minutes (target <= 10: missed)" in text and "joint epoch 5" in text and "move ranking 0.700" in text
