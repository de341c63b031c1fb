"""docs/results.md is generated from docs/results.json alone, and its sentences are computed."""

import json
import math
import sys
from pathlib import Path

import numpy as np
import pytest
from scipy import stats

ROOT = Path(__file__).resolve().parents[2]
sys.path.insert(0, str(ROOT / "bench"))

import results_doc  # noqa: E402


def test_results_md_matches_results_json():
    doc = json.loads((ROOT / "docs" / "results.json").read_text())
    assert (ROOT / "docs" / "results.md").read_text() == results_doc.markdown(doc), \
        "docs/results.md disagrees with docs/results.json: run bench/results_doc.py"


def test_results_json_has_provenance():
    doc = json.loads((ROOT / "docs" / "results.json").read_text())
    assert len(doc["commit"]) == 40 and len(doc["phantom_version"]) == 12
    assert {"results", "study", "doc"} <= set(doc["commands"]) and doc["torch_version"]
    folds = {r["run"] for r in doc["rows"] if r["chosen_on"] != "random"}
    assert len(folds) >= 2 and len(doc["subjects"]) >= 20


def _doc(gains):
    rows = []
    rng = np.random.default_rng(0)
    for k, g in enumerate(gains, start=1):
        base = 0.7 + 0.02 * rng.standard_normal()
        for model, value in (("image", base), ("net4", base + g)):
            rows.append({"run": k, "model": model, "chosen_on": "validation", "val_balanced_accuracy": value,
                         "val_accuracy": value, "val_roc_auc": value, "truth_balanced_accuracy": value,
                         "force_only_bad_rejected": 0.5, "train_accuracy": 0.9})
    return rows


def test_paired_comparison_uses_n_minus_1_degrees_of_freedom():
    gains = [0.05, 0.02, 0.04, 0.01, 0.03]
    rows = _doc(gains)
    c = results_doc.paired(rows, "net4", "image", "val_balanced_accuracy")
    a = [r["val_balanced_accuracy"] for r in rows if r["model"] == "net4"]
    b = [r["val_balanced_accuracy"] for r in rows if r["model"] == "image"]
    assert c["df"] == 4 and c["p_t"] == pytest.approx(stats.ttest_rel(a, b).pvalue)
    half = stats.t.ppf(0.975, 4) * np.std(gains, ddof=1) / math.sqrt(5)
    assert c["ci"] == pytest.approx((np.mean(gains) - half, np.mean(gains) + half))
    assert c["p_w"] == pytest.approx(stats.wilcoxon(np.array(a) - np.array(b)).pvalue)
    sentence = results_doc._sentence(c, "x")
    assert "t(4)" in sentence and "significant at the 5% level" in sentence and "not significant" not in sentence
    noisy = results_doc.paired(_doc([0.05, -0.04, 0.01, -0.02, 0.02]), "net4", "image", "val_balanced_accuracy")
    assert "not significant" in results_doc._sentence(noisy, "x")
