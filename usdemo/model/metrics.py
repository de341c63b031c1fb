"""Classification metrics of a good/bad quality model (sklearn.metrics underneath)."""

from __future__ import annotations

import warnings

import numpy as np
from sklearn import metrics as skm


def expected_calibration_error(y_true: np.ndarray, p_good: np.ndarray, bins: int = 10) -> float:
    """ECE over equal-width bins of the predicted class's confidence (Guo et al. 2017)."""
    y_true = np.asarray(y_true)
    p_good = np.asarray(p_good, dtype=np.float64)
    if len(y_true) == 0:
        return float("nan")
    pred = (p_good >= 0.5).astype(int)
    confidence = np.where(pred == 1, p_good, 1.0 - p_good)
    correct = (pred == y_true).astype(np.float64)
    edges = np.linspace(0.5, 1.0, bins + 1)
    which = np.clip(np.digitize(confidence, edges[1:-1], right=True), 0, bins - 1)
    ece = 0.0
    for b in range(bins):
        in_bin = which == b
        if in_bin.any():
            ece += in_bin.mean() * abs(correct[in_bin].mean() - confidence[in_bin].mean())
    return float(ece)


def _safe(fn, *args, **kwargs) -> float:
    # A metric undefined on this data (one class only) is NaN, not a warning-as-error.
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        try:
            return float(fn(*args, **kwargs))
        except ValueError:
            return float("nan")


def classification_metrics(y_true, p_good, threshold: float = 0.5) -> dict:
    """Accuracy, balanced accuracy, ROC-AUC, F1, confusion matrix, ECE, log loss."""
    y_true = np.asarray(y_true, dtype=np.int64)
    p_good = np.asarray(p_good, dtype=np.float64)
    pred = (p_good >= threshold).astype(np.int64)
    n = len(y_true)
    both = len(np.unique(y_true)) == 2
    eps = 1e-7
    return {
        "n": int(n),
        "positive_rate": float(y_true.mean()) if n else float("nan"),
        "accuracy": _safe(skm.accuracy_score, y_true, pred) if n else float("nan"),
        "balanced_accuracy": _safe(skm.balanced_accuracy_score, y_true, pred) if n else float("nan"),
        "roc_auc": _safe(skm.roc_auc_score, y_true, p_good) if both else float("nan"),
        "f1": _safe(skm.f1_score, y_true, pred, zero_division=0) if n else float("nan"),
        "precision": _safe(skm.precision_score, y_true, pred, zero_division=0) if n else float("nan"),
        "recall": _safe(skm.recall_score, y_true, pred, zero_division=0) if n else float("nan"),
        "log_loss": _safe(skm.log_loss, y_true, np.clip(p_good, eps, 1 - eps), labels=[0, 1]) if n else float("nan"),
        "ece": expected_calibration_error(y_true, p_good),
        # rows: true bad, true good; columns: predicted bad, predicted good
        "confusion": skm.confusion_matrix(y_true, pred, labels=[0, 1]).tolist() if n else [[0, 0], [0, 0]],
    }


def report(y_true, p_good, groups=None, threshold: float = 0.5) -> dict:
    """Overall metrics, plus the same per group (subject) when ``groups`` is given."""
    out = classification_metrics(y_true, p_good, threshold)
    if groups is not None:
        groups = np.asarray(groups, dtype=object)
        y_true, p_good = np.asarray(y_true), np.asarray(p_good)
        out["per_subject"] = {
            str(g): classification_metrics(y_true[groups == g], p_good[groups == g], threshold)
            for g in sorted(set(groups.tolist()))
        }
    return out


def scored_report(frames, rows, p_good, threshold: float = 0.5) -> dict:
    """Metrics of predictions on ``rows``: against the training labels (the annotators'
    merged votes, or the truth), against the phantom's truth where there is one
    (``vs_truth``), and the share of the frames that look acceptable but are bad by
    force that the model rejects (``force_only_bad``)."""
    rows, p_good = np.asarray(rows), np.asarray(p_good, dtype=np.float64)
    out = report(frames.label[rows], p_good, frames.subject[rows], threshold)
    truth = frames.truth[rows]
    known = truth >= 0
    if known.any():
        out["vs_truth"] = report(truth[known], p_good[known], None, threshold)
        trap = frames.force_only_bad[rows]
        out["force_only_bad"] = {"n": int(trap.sum()),
                                 "rejected": float(np.mean(p_good[trap] < threshold)) if trap.any() else float("nan"),
                                 "share_of_frames": float(trap.mean())}
    return out


def jsonable(value):
    """NaN/inf -> None and numpy scalars -> Python, so the JSON is valid for strict parsers."""
    if isinstance(value, dict):
        return {str(k): jsonable(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [jsonable(v) for v in value]
    if isinstance(value, np.generic):
        value = value.item()
    if isinstance(value, float) and not np.isfinite(value):
        return None
    return value
