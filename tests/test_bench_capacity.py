"""bench/capacity.py reads each point's figures from the publish's own JSON files, as they are written."""

import importlib.util
import sys
from pathlib import Path

import pytest

BENCH = Path(__file__).resolve().parents[1] / "bench"


def _capacity():
    sys.path.insert(0, str(BENCH))
    try:
        spec = importlib.util.spec_from_file_location("bench_capacity_under_test", BENCH / "capacity.py")
        module = importlib.util.module_from_spec(spec)
        spec.loader.exec_module(module)
        return module
    finally:
        sys.path.remove(str(BENCH))


def test_a_points_figures_come_from_the_results_and_guidance_files():
    cap = _capacity()
    results = {
        "per_subject": {"net4": {"balanced_accuracy": {"S1": [0.6, 0.8], "S2": [0.7], "S3": [0.9, 0.7]}}},
        "rows": [{"model": "net4", "sensitivity": 0.5, "sensitivity_spread": 1.0, "seconds": 30.0},
                 {"model": "net4", "sensitivity": 0.1, "sensitivity_spread": 1.0, "seconds": 30.0},
                 {"model": "image", "seconds": 60.0}],
        "force_use": {"net4": {"auc": 0.61}},
    }
    guidance = {"methods": [{"method": "cem", "success_rate": 0.25, "counts": {"reachable": 8},
                             "reachable": {"ci95": [0.07, 0.59]}, "spearman_q_qstar": {"median": 0.3}}]}
    f = cap.point_figures(results, guidance, folds=2, seeds=1)
    assert f["balanced_accuracy"]["mean"] == pytest.approx((0.7 + 0.7 + 0.8) / 3) and f["balanced_accuracy"]["n"] == 3
    lo, hi = f["balanced_accuracy"]["ci95"]
    assert lo < f["balanced_accuracy"]["mean"] < hi
    assert f["look_ok_auc"] == 0.61 and f["spearman_cem_median"] == 0.3
    assert f["sensitivity_ratio"] == {"median": pytest.approx(0.3), "at_least_a_third": 1, "runs": 2}
    assert f["cem_success"] == {"rate": 0.25, "ci95": [0.07, 0.59], "reachable": 8}
    assert f["train_minutes_per_fold"] == 1.0  # 120 s of training over 2 folds x 1 seed
    doc = {"points": {"small:32": f}, "command": "python bench/capacity.py", "commit": "abc", "folds": 2, "seeds": 1,
           "epochs": 3, "starts_per_subject": 4, "elapsed_min": 1.0}
    row = cap.table(doc).splitlines()[-1]
    assert row.startswith("| small:32 | 73.3 (") and "25.0 % [7.0, 59.0] of 8" in row
