"""The published set's two scripts at their --quick size, end to end, as CI-length smoke runs."""

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]


def _run(*args, cwd):
    env = {**os.environ, "PYTHONPATH": str(ROOT), "OMP_NUM_THREADS": "1"}
    return subprocess.run([sys.executable, *map(str, args)], cwd=cwd, env=env, capture_output=True, text=True, timeout=280)


@pytest.mark.slow
@pytest.mark.timeout(600)
def test_quick_ablation_then_guide_eval_end_to_end_and_resume(tmp_path):
    cache, results, guidance = tmp_path / "cache", tmp_path / "results.json", tmp_path / "guidance.json"
    run = _run(ROOT / "bench" / "results.py", "--quick", "--cache", cache, "--json", results, "--no-doc", cwd=tmp_path)
    assert run.returncode == 0, run.stderr[-2000:]
    doc = json.loads(results.read_text())
    assert doc["quick"] and set(doc["per_subject"]) == {"image", "net4"} and doc["training"]["seeds"] == 2
    assert len(doc["per_subject"]["net4"]["balanced_accuracy"]) == 4  # every subject held out once
    assert {c["a"] for c in doc["comparisons"]["balanced_accuracy"]} == {"net4"}
    ablation = next(cache.glob("ablation-*"))
    again = _run(ROOT / "bench" / "results.py", "--quick", "--cache", cache, "--json", results, "--no-doc", cwd=tmp_path)
    assert again.returncode == 0, again.stderr[-2000:]
    assert json.loads(results.read_text())["per_subject"] == doc["per_subject"]  # read back, not retrained
    assert "image:" not in again.stdout  # no model trained again
    run = _run(ROOT / "bench" / "guide_eval.py", "--quick", "--ablation", ablation, "--json", guidance, cwd=tmp_path)
    assert run.returncode == 0, run.stderr[-2000:]
    g = json.loads(guidance.read_text())
    assert len(g["folds"]) == 2 and len(g["starts_detail"]) == 12 and g["phantom_version"] and g["commit"]
    labels = [m["method"] for m in g["methods"]]
    assert {"paper:100", "cem:100", "random-accept", "random", "stay"} <= set(labels)
    assert all(m["all"]["ci95"] is not None for m in g["methods"])
    perf = tmp_path / "performance.md"
    perf.write_text("# Performance\n")
    run = _run(ROOT / "bench" / "guidance_report.py", "--eval", guidance, "--timing", tmp_path / "none.json",
               "--md", tmp_path / "guidance.md", "--performance", perf, cwd=tmp_path)
    assert run.returncode == 0, run.stderr[-2000:]
    md = (tmp_path / "guidance.md").read_text()
    assert "random-accept" in md and "Wilson" in md and "<!-- guidance:begin" in perf.read_text()
    run = _run(ROOT / "bench" / "results_doc.py", results, cwd=tmp_path)
    assert run.returncode == 0 and (tmp_path / "img" / "ablation-box.png").exists(), run.stderr[-2000:]
