"""How far to trust the labels: agreement between annotators.

All statistics take an (n_frames, n_annotators) int8 matrix, 1 / 0 / -1 absent. How
each one treats missing labels (docs/annotation.md explains how to read them):

- raw agreement: per frame, the share of annotator pairs that agree, averaged over the
  frames with >= 2 labels (each frame counts once);
- Cohen's kappa (scikit-learn) and the per-pair raw agreement and AC1: the frames both
  annotators of the pair labelled;
- Fleiss' kappa (statsmodels): only the frames every annotator labelled, because its
  formula needs the same number of ratings per frame;
- Krippendorff's alpha, nominal (the ``krippendorff`` package): every frame with >= 2
  labels, which is how alpha is defined for missing data;
- Gwet's AC1 (written here: no maintained library has it): agreement over frames with
  >= 2 labels, class shares over frames with >= 1 label (Gwet 2014, eq. for missing
  ratings; as in the irrCAC reference code).

A statistic that is undefined on the data (e.g. everybody said 1 on every frame, so
chance agreement is 1) is ``None``, never a made-up number.
"""

from __future__ import annotations

import math
import warnings
from itertools import combinations

import numpy as np

from usdemo.annotate.edits import ABSENT, BAD, GOOD


def _finite(value) -> float | None:
    value = float(value)
    return value if math.isfinite(value) else None


def _quiet(fn, *args, **kwargs):
    # The libraries warn (and return nan) when a statistic is undefined; that case is
    # reported as None, so the warning would only be noise (and an error under pytest).
    with warnings.catch_warnings(), np.errstate(all="ignore"):
        warnings.simplefilter("ignore")
        try:
            return _finite(fn(*args, **kwargs))
        except (ValueError, ZeroDivisionError):
            return None


def _counts(matrix: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Per frame: ratings of 0 and of 1 -> (n_i, 2) table, and the number of ratings."""
    table = np.stack([np.count_nonzero(matrix == BAD, axis=1), np.count_nonzero(matrix == GOOD, axis=1)], axis=1)
    return table, table.sum(axis=1)


def raw_agreement(matrix: np.ndarray) -> float | None:
    """Mean over frames with >= 2 labels of the share of agreeing annotator pairs."""
    table, r = _counts(np.asarray(matrix))
    use = r >= 2
    if not use.any():
        return None
    t, r = table[use].astype(np.float64), r[use].astype(np.float64)
    return float(np.mean((t * (t - 1)).sum(axis=1) / (r * (r - 1))))


def gwet_ac1(matrix: np.ndarray) -> float | None:
    """Gwet's AC1 for any number of annotators with missing labels (nominal, 2 classes).

    p_a = mean over frames with r_i >= 2 of sum_k r_ik (r_ik - 1) / (r_i (r_i - 1));
    pi_k = mean over frames with r_i >= 1 of r_ik / r_i;
    p_e = sum_k pi_k (1 - pi_k) / (q - 1) with q = 2 classes;  AC1 = (p_a - p_e) / (1 - p_e).
    """
    table, r = _counts(np.asarray(matrix))
    p_a = raw_agreement(matrix)
    if p_a is None:
        return None
    rated = r >= 1
    pi = (table[rated] / r[rated, None]).mean(axis=0)
    p_e = float((pi * (1.0 - pi)).sum() / (2 - 1))
    if p_e >= 1.0:
        return None
    return (p_a - p_e) / (1.0 - p_e)


def cohen_kappa(a: np.ndarray, b: np.ndarray) -> float | None:
    """Cohen's kappa of two annotators over the frames both labelled (scikit-learn)."""
    from sklearn.metrics import cohen_kappa_score

    both = (np.asarray(a) != ABSENT) & (np.asarray(b) != ABSENT)
    if not both.any():
        return None
    return _quiet(cohen_kappa_score, np.asarray(a)[both], np.asarray(b)[both], labels=[BAD, GOOD])


def fleiss_kappa(matrix: np.ndarray) -> tuple[float | None, int]:
    """Fleiss' kappa (statsmodels) over the frames every annotator labelled, and their count."""
    from statsmodels.stats.inter_rater import fleiss_kappa as _fleiss

    matrix = np.asarray(matrix)
    complete = (matrix != ABSENT).all(axis=1)
    n = int(np.count_nonzero(complete))
    if n == 0 or matrix.shape[1] < 2:
        return None, n
    table, _ = _counts(matrix[complete])
    return _quiet(_fleiss, table, method="fleiss"), n


def krippendorff_alpha(matrix: np.ndarray) -> float | None:
    """Krippendorff's alpha, nominal, with missing labels (the ``krippendorff`` package)."""
    import krippendorff

    matrix = np.asarray(matrix)
    if matrix.shape[1] < 2 or not ((matrix != ABSENT).sum(axis=1) >= 2).any():
        return None
    data = np.where(matrix == ABSENT, np.nan, matrix.astype(np.float64)).T
    return _quiet(krippendorff.alpha, reliability_data=data, level_of_measurement="nominal", value_domain=[BAD, GOOD])


# What each figure says, in plain words (the CLI report and the review panel both show these).
MEANINGS = {
    "raw_agreement": "share of annotator pairs giving a frame the same label",
    "fleiss_kappa": "agreement beyond chance, over frames everyone labelled (1 perfect, 0 chance)",
    "krippendorff_alpha": "agreement beyond chance, missing labels allowed (above 0.8 reliable, below 0.67 doubtful)",
    "gwet_ac1": "agreement beyond chance that stays fair when most frames are one class (1 perfect, 0 chance)",
}
TERMS = {
    "raw_agreement": "raw agreement",
    "fleiss_kappa": "Fleiss' kappa",
    "krippendorff_alpha": "Krippendorff's alpha",
    "gwet_ac1": "Gwet's AC1",
}


def strength(value: float | None) -> str:
    """A chance-corrected statistic in words (Landis & Koch's bands, the usual reading)."""
    if value is None:
        return "cannot be computed on these labels"
    for limit, word in ((0.0, "no better than chance"), (0.2, "slight"), (0.4, "fair"), (0.6, "moderate"), (0.8, "substantial")):
        if value <= limit:
            return word
    return "almost perfect"


def summary_lines(report: dict) -> list[tuple[str, float | None, str]]:
    """(term, value, plain meaning) for the headline figures of an :func:`agreement_report`."""
    out = []
    for key, term in TERMS.items():
        value = report.get(key)
        meaning = MEANINGS[key]
        if key != "raw_agreement":
            meaning = f"{strength(value)}: {meaning}"
        out.append((term, value, meaning))
    return out


def pair_key(a: str, b: str) -> str:
    # '/' cannot occur in an annotator name, so the key splits back unambiguously.
    return f"{a}/{b}"


def agreement_report(matrix: np.ndarray, annotators: list[str], session_ids: list[str] | np.ndarray | None = None,
                     frames: np.ndarray | None = None, pairs: bool = True) -> dict:
    """Every statistic above plus per-annotator counts and the list of disagreements.

    ``frames`` (default 0..n-1) and ``session_ids`` label the rows in the disagreement
    list when the matrix pools several recordings. ``pairs=False`` leaves out the
    per-pair figures (Cohen's kappa needs scikit-learn, slow to load), for a view that
    shows only the headline ones.
    """
    matrix = np.asarray(matrix, dtype=np.int8)
    n_frames, n_ann = matrix.shape
    table, r = _counts(matrix)
    frames = np.arange(n_frames) if frames is None else np.asarray(frames)
    pair_list = []
    for i, j in combinations(range(n_ann), 2) if pairs else ():
        both = (matrix[:, i] != ABSENT) & (matrix[:, j] != ABSENT)
        sub = matrix[both][:, [i, j]]
        pair_list.append({
            "annotators": [annotators[i], annotators[j]],
            "n_frames": int(both.sum()),
            "raw_agreement": float(np.mean(sub[:, 0] == sub[:, 1])) if both.any() else None,
            "cohen_kappa": cohen_kappa(matrix[:, i], matrix[:, j]),
            "gwet_ac1": gwet_ac1(sub),
        })
    fk, fk_n = fleiss_kappa(matrix)
    per_annotator = {}
    for j, name in enumerate(annotators):
        good = int(np.count_nonzero(matrix[:, j] == GOOD))
        bad = int(np.count_nonzero(matrix[:, j] == BAD))
        per_annotator[name] = {
            "n_labelled": good + bad,
            "n_good": good,
            "n_bad": bad,
            "rate_good": good / (good + bad) if good + bad else None,
            "coverage": (good + bad) / n_frames if n_frames else None,
        }
    split = np.flatnonzero((table[:, 0] > 0) & (table[:, 1] > 0))
    disagreements = []
    for i in split:
        entry = {"frame": int(frames[i])}
        if session_ids is not None:
            entry = {"session_id": str(session_ids[i]), **entry}
        entry["labels"] = {name: (None if v == ABSENT else int(v)) for name, v in zip(annotators, matrix[i])}
        disagreements.append(entry)
    n_ratings = int(r.sum())
    return {
        "annotators": list(annotators),
        "n_frames": int(n_frames),
        "n_frames_labelled": int(np.count_nonzero(r >= 1)),
        "n_frames_pairable": int(np.count_nonzero(r >= 2)),
        "n_frames_complete": fk_n,
        "raw_agreement": raw_agreement(matrix),
        "full_agreement": float(np.mean((table[r >= 2] == 0).any(axis=1))) if (r >= 2).any() else None,
        "cohen_kappa": {pair_key(*p["annotators"]): p["cohen_kappa"] for p in pair_list},
        "pairs": pair_list,
        "fleiss_kappa": fk,
        "krippendorff_alpha": krippendorff_alpha(matrix),
        "gwet_ac1": gwet_ac1(matrix),
        "prevalence_good": float(table[:, 1].sum() / n_ratings) if n_ratings else None,
        "per_annotator": per_annotator,
        "n_disagreements": len(disagreements),
        "disagreements": disagreements,
    }


def pooled_report(parts: list[tuple[str, list[str], np.ndarray]]) -> dict:
    """Agreement over a study: ``parts`` are (session_id, annotators, matrix) per recording.

    Annotators are matched by name; one who did not label a recording counts as absent
    there. The result is the pooled statistics plus ``recordings``, each recording's own.
    """
    names: list[str] = []
    for _, ann, _ in parts:
        names.extend(a for a in ann if a not in names)
    blocks, sessions, frames, per_recording = [], [], [], []
    for session_id, ann, matrix in parts:
        matrix = np.asarray(matrix, dtype=np.int8)
        block = np.full((matrix.shape[0], len(names)), ABSENT, dtype=np.int8)
        for j, a in enumerate(ann):
            block[:, names.index(a)] = matrix[:, j]
        blocks.append(block)
        sessions.extend([session_id] * matrix.shape[0])
        frames.append(np.arange(matrix.shape[0]))
        per_recording.append({"session_id": session_id, **agreement_report(matrix, list(ann))})
    pooled = np.concatenate(blocks) if blocks else np.empty((0, len(names)), dtype=np.int8)
    report = agreement_report(pooled, names, session_ids=sessions, frames=np.concatenate(frames) if frames else None)
    report["recordings"] = per_recording
    return report
