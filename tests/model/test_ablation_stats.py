"""Paired by held-out subject: the tests, the power figure, the pairing guard, force AUC."""

import math

import numpy as np
import pytest
from scipy import stats

from usdemo.errors import ConfigError
from usdemo.model.ablation_stats import (
    HeldOut,
    auc,
    balanced_accuracy,
    check_pairing,
    comparisons,
    detectable_difference,
    force_use,
    paired,
    per_subject,
    run_to_run,
)


class Frames:
    """What the statistics read of a study's frames."""

    def __init__(self, subjects, label, truth, q_image):
        self.subject = np.asarray(subjects, dtype=object)
        self.label = np.asarray(label, dtype=np.int64)
        self.truth = np.asarray(truth, dtype=np.int64)
        self.q_image = np.asarray(q_image, dtype=np.float64)


def _frames(n_subjects=6, per=20, seed=0):
    rng = np.random.default_rng(seed)
    subjects = np.repeat([f"S{i:02d}" for i in range(n_subjects)], per)
    truth = rng.integers(0, 2, len(subjects))
    return Frames(subjects, truth, truth, rng.random(len(subjects)))


def test_detectable_difference_matches_the_closed_form():
    # large n: the normal approximation (z_0.975 + z_0.8) * sd / sqrt(n)
    sd, n = 0.066, 2000
    closed = (stats.norm.ppf(0.975) + stats.norm.ppf(0.8)) * sd / math.sqrt(n)
    assert detectable_difference(sd, n) == pytest.approx(closed, rel=2e-3)
    # small n: the paired t-test has exactly 80 % power at that difference (noncentral t)
    n = 24
    d = detectable_difference(sd, n) / sd
    crit = stats.t.ppf(0.975, n - 1)
    nc = d * math.sqrt(n)
    power = stats.nct.sf(crit, n - 1, nc) + stats.nct.cdf(-crit, n - 1, nc)
    assert power == pytest.approx(0.8, abs=1e-4)
    assert detectable_difference(0.0, n) == 0.0 and math.isnan(detectable_difference(0.1, 1))


def test_paired_is_the_textbook_paired_t_and_wilcoxon():
    rng = np.random.default_rng(1)
    a = {f"s{i}": 0.7 + 0.05 * rng.standard_normal() for i in range(24)}
    b = {k: v - 0.02 + 0.03 * rng.standard_normal() for k, v in a.items()}
    c = paired(a, b)
    x = np.array([a[k] - b[k] for k in sorted(a)])
    assert c["n"] == 24 and c["df"] == 23 and c["mean"] == pytest.approx(x.mean())
    assert c["p_t"] == pytest.approx(stats.ttest_rel([a[k] for k in sorted(a)], [b[k] for k in sorted(a)]).pvalue)
    assert c["p_wilcoxon"] == pytest.approx(stats.wilcoxon(x).pvalue)
    half = stats.t.ppf(0.975, 23) * x.std(ddof=1) / math.sqrt(24)
    assert c["ci95"] == pytest.approx([x.mean() - half, x.mean() + half])
    assert c["detectable_80"] == pytest.approx(detectable_difference(x.std(ddof=1), 24))


def test_holm_over_the_family():
    from statsmodels.stats.multitest import multipletests

    rng = np.random.default_rng(2)
    table = {m: {"balanced_accuracy": {f"s{i}": [0.7 + g + 0.03 * rng.standard_normal()] for i in range(12)}}
             for m, g in (("image", 0.0), ("net1", 0.01), ("net2", 0.05), ("net4", 0.0))}
    rows = comparisons(table, [("net1", "image"), ("net2", "image"), ("net4", "image")], "balanced_accuracy")
    raw = [r["p_t"] for r in rows]
    assert [r["p_t_holm"] for r in rows] == pytest.approx(list(multipletests(raw, method="holm")[1]))
    assert all(r["detectable_80_holm"] > r["detectable_80"] for r in rows)


def test_pairing_refuses_folds_that_share_subjects():
    frames = _frames(4, 10)
    rows = np.arange(len(frames.subject))
    s0 = rows[np.isin(frames.subject, ["S00", "S01"])]
    s1 = rows[np.isin(frames.subject, ["S01", "S02", "S03"])]  # S01 in both folds
    held = [HeldOut("net4", 0, 1, s0, np.full(len(s0), 0.6)), HeldOut("net4", 0, 2, s1, np.full(len(s1), 0.6))]
    with pytest.raises(ConfigError, match="subject S01 is held out in folds 1 and 2"):
        check_pairing(held, frames.subject)
    ok = [HeldOut("net4", 0, 1, s0, np.full(len(s0), 0.6)),
          HeldOut("net4", 0, 2, rows[np.isin(frames.subject, ["S02", "S03"])], np.full(20, 0.6))]
    check_pairing(ok, frames.subject)


def test_per_subject_figures_average_seeds_and_spread_is_measured():
    frames = _frames(4, 10)
    rows = np.arange(len(frames.subject))
    right = frames.label.astype(float)
    held = [HeldOut("net4", 0, 1, rows, right), HeldOut("net4", 1, 1, rows, 1 - right)]
    table = per_subject(held, frames)
    assert all(v == [1.0, 0.0] for v in table["net4"]["balanced_accuracy"].values())
    spread = run_to_run(table, "net4", "balanced_accuracy")
    assert spread["seeds"] == 2 and spread["sd_of_mean"] == pytest.approx(np.std([1.0, 0.0], ddof=1))


def test_balanced_accuracy_over_the_classes_present_and_rank_auc():
    assert balanced_accuracy(np.array([1, 1, 1]), np.array([1, 0, 1])) == pytest.approx(2 / 3)
    assert balanced_accuracy(np.array([0, 1]), np.array([0, 0])) == 0.5
    from sklearn.metrics import roc_auc_score

    rng = np.random.default_rng(3)
    y = rng.integers(0, 2, 200).astype(bool)
    s = np.round(rng.random(200), 1)  # ties
    assert auc(s, y) == pytest.approx(roc_auc_score(y, s))


def test_force_use_reads_only_look_ok_frames():
    frames = _frames(6, 40, seed=4)
    rows = np.arange(len(frames.subject))
    look_ok = frames.q_image >= 0.5
    knows_force = np.where(frames.truth == 1, 0.9, 0.1)  # separates force-ok from force-bad perfectly
    blind = np.full(len(rows), 0.7)
    held = [HeldOut("net4", 0, 1, rows, knows_force), HeldOut("image", 0, 1, rows, blind)]
    out = force_use(held, frames, boot=50)
    assert out["net4"]["auc"] == 1.0 and out["image"]["auc"] == 0.5
    assert out["net4"]["n_force_bad"] == int((look_ok & (frames.truth == 0)).sum())
    assert out["net4"]["rejected"] == 1.0 and out["image"]["rejected"] == 0.0 and out["image"]["accepted"] == 1.0
    vs = out["net4"]["vs_image"]
    assert vs["difference"] == pytest.approx(0.5) and vs["ci95"][0] > 0
