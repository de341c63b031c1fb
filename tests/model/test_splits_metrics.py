"""Per-subject splits never leak a subject; metrics agree with sklearn's definitions."""

import numpy as np
import pytest
from sklearn import metrics as skm

from usdemo.errors import ConfigError
from usdemo.model import classification_metrics, leave_one_subject_out, make_split, report, subject_kfold
from usdemo.model.metrics import expected_calibration_error, jsonable

SUBJECTS = np.array(["a"] * 30 + ["b"] * 20 + ["c"] * 25 + ["d"] * 15 + ["e"] * 10, dtype=object)


def _no_leak(split):
    assert not set(SUBJECTS[split.train]) & set(SUBJECTS[split.val])
    assert len(split.train) + len(split.val) == len(SUBJECTS)
    assert not np.intersect1d(split.train, split.val).size


def test_subject_holdout():
    split = make_split(SUBJECTS, "subject")
    _no_leak(split)
    assert split.val_subjects == ("e",) and not split.leaky
    chosen = make_split(SUBJECTS, "subject", val_subject="b")
    assert set(SUBJECTS[chosen.val]) == {"b"}
    assert chosen.describe(SUBJECTS)["train_subjects"] == ["a", "c", "d", "e"]
    with pytest.raises(ConfigError, match="not in the data"):
        make_split(SUBJECTS, "subject", val_subject="zz")
    with pytest.raises(ConfigError, match="one subject"):
        make_split(np.array(["a"] * 5, dtype=object), "subject")


def test_loso_and_group_kfold_never_share_a_subject():
    folds = leave_one_subject_out(SUBJECTS)
    assert [f.val_subjects for f in folds] == [("a",), ("b",), ("c",), ("d",), ("e",)]
    for split in folds + subject_kfold(SUBJECTS, 3):
        _no_leak(split)
    assert sorted(np.concatenate([f.val for f in subject_kfold(SUBJECTS, 3)]).tolist()) == list(range(len(SUBJECTS)))
    with pytest.raises(ConfigError, match=r"needs 2 <= k <= number of subjects"):
        subject_kfold(SUBJECTS, 6)


def test_random_split_is_flagged_leaky():
    split = make_split(SUBJECTS, "random", val_fraction=0.25, seed=1)
    assert split.leaky and split.describe(SUBJECTS)["leaky"]
    assert len(split.val) == 25
    assert set(SUBJECTS[split.train]) & set(SUBJECTS[split.val])  # the leak itself
    assert make_split(SUBJECTS, "none").val.size == 0


def test_metrics_match_sklearn():
    rng = np.random.default_rng(0)
    y = rng.integers(0, 2, 200)
    p = np.clip(y * 0.6 + rng.normal(0.2, 0.25, 200), 0, 1)
    m = classification_metrics(y, p)
    pred = (p >= 0.5).astype(int)
    assert m["accuracy"] == pytest.approx(skm.accuracy_score(y, pred))
    assert m["balanced_accuracy"] == pytest.approx(skm.balanced_accuracy_score(y, pred))
    assert m["roc_auc"] == pytest.approx(skm.roc_auc_score(y, p))
    assert m["f1"] == pytest.approx(skm.f1_score(y, pred))
    assert m["confusion"] == skm.confusion_matrix(y, pred).tolist()
    per = report(y, p, np.where(np.arange(200) < 100, "x", "y"))["per_subject"]
    assert set(per) == {"x", "y"} and per["x"]["n"] == 100


def test_calibration_error():
    rng = np.random.default_rng(1)
    p = rng.uniform(0, 1, 100_000)
    y = (rng.uniform(0, 1, p.size) < p).astype(int)  # calibrated by construction
    assert expected_calibration_error(y, p) < 0.01
    assert expected_calibration_error(np.zeros(10, int), np.full(10, 0.9)) == pytest.approx(0.9)


def test_one_class_gives_nan_not_an_error():
    m = classification_metrics(np.ones(5, int), np.full(5, 0.7))
    assert np.isnan(m["roc_auc"]) and m["accuracy"] == 1.0
    assert jsonable(m)["roc_auc"] is None
