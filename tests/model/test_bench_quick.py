"""The published set from its one command (bench/publish.py) at the --quick size, end to end; guide-eval resumed."""

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]


def _run(*args, cwd):
    env = {**os.environ, "PYTHONPATH": str(ROOT), "OMP_NUM_THREADS": "1"}
    return subprocess.run([sys.executable, *map(str, args)], cwd=cwd, env=env, capture_output=True, text=True, timeout=400)


@pytest.mark.slow
@pytest.mark.timeout(900)
def test_quick_published_set_end_to_end(tmp_path, capsys):
    cache, docs = tmp_path / "cache", tmp_path / "docs"
    run = _run(ROOT / "bench" / "publish.py", "--quick", "--jobs", "1", "--cache", cache, "--docs", docs, cwd=tmp_path)
    assert run.returncode == 0, run.stderr[-3000:]
    assert "time: ablation" in run.stdout
    doc = json.loads((docs / "results.json").read_text())
    assert doc["quick"] and set(doc["per_subject"]) == {"image", "net4"} and doc["training"]["seeds"] == 2
    assert len(doc["per_subject"]["net4"]["balanced_accuracy"]) == 4  # every subject held out once
    assert {c["a"] for c in doc["comparisons"]["balanced_accuracy"]} == {"net4"}
    assert (docs / "results.md").exists() and (docs / "img" / "ablation-box.png").stat().st_size > 5000
    g = json.loads((docs / "guidance.json").read_text())
    assert len(g["folds"]) == 2 and len(g["starts_detail"]) == 12 and g["phantom_version"] and g["commit"]
    assert {"paper:100", "cem:100", "random-accept", "random", "stay"} <= {m["method"] for m in g["methods"]}
    assert all(m["all"]["ci95"] is not None for m in g["methods"])
    assert len(g["good_views"]["starts"]) == 8 and {r["method"] for r in g["good_views"]["summary"]} == {
        m["method"] for m in g["methods"]}  # 2 good views per subject, every method
    md = (docs / "guidance.md").read_text()
    assert "random-accept" in md and "Wilson" in md and "On a good view already" in md and "good view: stay" in md and "<!-- guidance:begin" in (docs / "performance.md").read_text()
    # resumed: the guide-eval folds are read back from their cache, the same figures (the ablation's read-back is
    # tests/model/test_cli.py's)
    ablation = next(cache.glob("ablation-*"))
    sys.path.insert(0, str(ROOT / "bench"))
    import guide_eval  # in this process: no second start of torch

    assert guide_eval.main(["--quick", "--ablation", str(ablation), "--json", str(tmp_path / "again.json")]) == 0
    assert capsys.readouterr().out.count("read back") == 2
    assert json.loads((tmp_path / "again.json").read_text())["methods"] == g["methods"]


def test_quick_refuses_the_published_docs(capsys):
    sys.path.insert(0, str(ROOT / "bench"))
    import publish

    with pytest.raises(SystemExit, match="--quick writes smoke figures"):
        publish.main(["--quick"])
