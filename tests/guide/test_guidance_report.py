"""docs/guidance.md is generated from docs/guidance.json, which is the held-out design it claims to be."""

import json
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]
sys.path.insert(0, str(ROOT / "bench"))

import guidance_report  # noqa: E402


def _docs():
    doc = json.loads((ROOT / "docs" / "guidance.json").read_text())
    timing_path = ROOT / "docs" / "guidance-timing.json"
    return doc, (json.loads(timing_path.read_text()) if timing_path.exists() else None)


def test_guidance_md_matches_guidance_json():
    doc, timing = _docs()
    assert (ROOT / "docs" / "guidance.md").read_text() == guidance_report.guidance_md(doc, timing), \
        "docs/guidance.md disagrees with docs/guidance.json: run bench/guidance_report.py"


def test_guidance_json_is_every_subject_held_out_with_provenance():
    doc, _ = _docs()
    assert len(doc["commit"]) == 40 and doc["phantom_version"] and doc["ablation"]["trained_by_commits"]
    subjects = [s for f in doc["folds"] for s in f["subjects"]]
    assert len(subjects) == len(set(subjects)) >= 20 and not doc["quick"]
    assert len(doc["starts_detail"]) >= 200
    labels = {m["method"] for m in doc["methods"]}
    assert {"stay", "random"} <= labels and any(label.endswith("random-accept") for label in labels)
