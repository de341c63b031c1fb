"""docs/results.md is generated from docs/results.json alone, and its sentences are computed."""

import json
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]
sys.path.insert(0, str(ROOT / "bench"))

import results_doc  # noqa: E402


def test_results_md_matches_results_json():
    doc = json.loads((ROOT / "docs" / "results.json").read_text())
    assert (ROOT / "docs" / "results.md").read_text() == results_doc.markdown(doc), \
        "docs/results.md disagrees with docs/results.json: run bench/results_doc.py"


def test_results_json_is_the_powered_design_with_provenance():
    doc = json.loads((ROOT / "docs" / "results.json").read_text())
    assert len(doc["commit"]) == 40 and len(doc["phantom_version"]) == 12 and doc["trained_by_commits"] and doc["opened_by_commits"]
    assert {"results", "study", "doc"} <= set(doc["commands"]) and doc["torch_version"] and not doc["quick"]
    assert {"image", "net1", "net2", "net3", "net4"} <= set(doc["per_subject"])
    per_subject = doc["per_subject"]["net4"]["balanced_accuracy"]
    assert len(per_subject) >= 20 and all(len(v) >= 3 for v in per_subject.values())  # subjects x seeds
    assert len(doc["subjects"]) >= 20 and doc["training"]["seeds"] >= 3
    assert {"image truth", "image truth, learned", "image truth + wrench"} <= set(doc["ceiling"]["per_subject"])


def _comparison(mean, **changes):
    c = {"a": "net4", "b": "image", "metric": "balanced_accuracy", "n": 24, "mean": mean, "sd": 0.05,
         "ci95": [mean - 0.02, mean + 0.02], "t": 3.0, "df": 23, "p_t": 0.006, "p_wilcoxon": 0.01, "p_t_holm": 0.02,
         "p_wilcoxon_holm": 0.03, "higher": 18, "lower": 6, "detectable_80": 0.03, "detectable_80_holm": 0.04}
    return {**c, **changes}


def test_a_sentence_calls_significant_only_what_both_tests_hold_after_holm():
    assert "significant after Holm's correction by both tests" in results_doc.sentence(_comparison(0.04))
    weak = results_doc.sentence(_comparison(0.04, p_wilcoxon_holm=0.08))
    assert "Not significant" in weak and "detects 3.0 points at 80 % power" in weak
    assert "t(23)" in weak and "Holm" in weak


def test_the_generated_page_reads_its_verdicts_off_the_comparisons():
    doc = json.loads((ROOT / "docs" / "results.json").read_text())
    md = results_doc.markdown(doc)
    for c in doc["comparisons"]["balanced_accuracy"]:
        assert results_doc.sentence(c) in md
    assert "does Net4 beat Net1-Net3?" in md and "## The phantom's ceiling" in md


@pytest.mark.parametrize("name", ["ablation.png", "ablation-box.png"])
def test_the_charts_are_drawn_from_the_file(tmp_path, name):
    md, png = results_doc.render(ROOT / "docs" / "results.json", docs=tmp_path)
    assert (tmp_path / "img" / name).stat().st_size > 5000 and md.read_text() == (ROOT / "docs" / "results.md").read_text()


def test_the_sensitivity_table_counts_every_run_against_a_third_of_the_spread():
    rows = [{"model": "net4", "sensitivity": s, "sensitivity_spread": 1.0} for s in (0.2, 0.5, 0.9)]
    rows += [{"model": "net1", "sensitivity": s, "sensitivity_spread": 2.0} for s in (1.0, 2.0)]
    rows += [{"model": "image", "sensitivity": None, "sensitivity_spread": None}]
    text = "\n".join(results_doc.sensitivity_section({"rows": rows}, ["image", "net1", "net4"]))
    assert "| Net4 | 3 | 0.50 | 0.20 to 0.90 | 2 | **missed** |" in text
    assert "| Net1 | 2 | 0.75 | 0.50 to 1.00 | 2 | **met** |" in text
    assert "image only" not in text.split("|---|")[-1]  # no figure for a model without a branch
