"""The ablation's figures, paired by held-out subject: tests, power, run-to-run spread, force use.

Every subject is held out once per seed (grouped k-fold), so each (model, seed) gives one
figure per subject; seeds are averaged per subject and models are compared on those
subject pairs (24 on the 24-subject study), never on folds. For each comparison:
the mean difference with its 95 % t interval, a paired t-test and a Wilcoxon
signed-rank test, both Holm-corrected over the family of comparisons, and the
smallest difference the design detects with 80 % power (paired t, two-sided) given
the measured sd of the differences.

Force use is measured where it is the only thing that can tell: among the held-out
frames that *look* acceptable (the phantom's image part of q* >= 0.5), the ROC-AUC with
which a model's p_good separates the good ones from those bad by force, beside the
share of force-bad frames rejected and force-ok frames accepted at the threshold.
"""

from __future__ import annotations

import dataclasses
import json
import math
import warnings
from pathlib import Path

import numpy as np
from scipy import stats

from usdemo.errors import ConfigError

LOOK_OK = 0.5  # the phantom's image part of q* at or above which a frame looks acceptable
ALPHA, POWER = 0.05, 0.80


@dataclasses.dataclass
class HeldOut:
    """One trained model's predictions on the frames it never saw (its fold's test subjects)."""

    model: str
    seed_index: int
    run: int
    rows: np.ndarray  # indices into the study's frames
    p_good: np.ndarray


def read_held_out(out: str | Path) -> list[HeldOut]:
    """Every finished model of an ablation folder (``row.json`` + ``test_scores.npz``), the
    leaky random-split run and the warm starts left out."""
    found = []
    for row_path in sorted(Path(out).glob("run-[0-9]*/**/row.json")):
        folder = row_path.parent
        if folder.name == "warm-start" or not (folder / "test_scores.npz").exists():
            continue
        row = json.loads(row_path.read_text())
        with np.load(folder / "test_scores.npz") as z:
            found.append(HeldOut(row["model"], int(row.get("seed_index", 0)), int(row["run"]),
                                 z["rows"].astype(np.int64), z["p_good"].astype(np.float64)))
    return found


def balanced_accuracy(y: np.ndarray, predicted: np.ndarray) -> float:
    """Mean recall over the classes present (a subject with one class: that class's recall)."""
    recalls = [float(np.mean(predicted[y == c] == c)) for c in (0, 1) if np.any(y == c)]
    return float(np.mean(recalls)) if recalls else math.nan


def auc(scores: np.ndarray, positive: np.ndarray) -> float:
    """ROC-AUC by ranks (ties count half); NaN without both classes."""
    positive = np.asarray(positive, dtype=bool)
    n1, n0 = int(positive.sum()), int((~positive).sum())
    if not n1 or not n0:
        return math.nan
    ranks = stats.rankdata(scores)
    return float((ranks[positive].sum() - n1 * (n1 + 1) / 2) / (n1 * n0))


def check_pairing(held: list[HeldOut], subjects: np.ndarray) -> None:
    """Per (model, seed), every test frame once and every subject in one fold only."""
    groups: dict = {}
    for h in held:
        groups.setdefault((h.model, h.seed_index), []).append(h)
    for (model, seed), hs in groups.items():
        owner: dict = {}
        for h in hs:
            for s in sorted(set(subjects[h.rows].tolist())):
                if s in owner and owner[s] != h.run:
                    raise ConfigError(f"{model} seed {seed}: subject {s} is held out in folds {owner[s]} and {h.run}; "
                                      "pairing by subject needs folds whose test subjects are disjoint")
                owner[s] = h.run
        rows = np.concatenate([h.rows for h in hs])
        if len(np.unique(rows)) != len(rows):
            raise ConfigError(f"{model} seed {seed}: a test frame is scored twice; the folds overlap")


def per_subject(held: list[HeldOut], frames, threshold: float = 0.5) -> dict:
    """model -> metric -> subject -> [value per seed] (seeds in order)."""
    check_pairing(held, frames.subject)
    out: dict = {}
    for h in sorted(held, key=lambda h: (h.model, h.seed_index, h.run)):
        pred = (h.p_good >= threshold).astype(np.int64)
        subj = frames.subject[h.rows]
        for s in sorted(set(subj.tolist())):
            m = subj == s
            votes, truth = frames.label[h.rows][m], frames.truth[h.rows][m]
            values = {"balanced_accuracy": balanced_accuracy(votes, pred[m]), "accuracy": float(np.mean(votes == pred[m])),
                      "truth_balanced_accuracy": (balanced_accuracy(truth, pred[m]) if np.all(truth >= 0) else math.nan)}
            for metric, v in values.items():
                out.setdefault(h.model, {}).setdefault(metric, {}).setdefault(s, []).append(v)
    return out


def subject_means(table: dict, model: str, metric: str) -> dict:
    """subject -> mean over seeds."""
    return {s: float(np.nanmean(v)) for s, v in table[model][metric].items()}


def detectable_difference(sd: float, n: int, alpha: float = ALPHA, power: float = POWER) -> float:
    """The smallest mean paired difference a two-sided paired t-test on n pairs detects
    with ``power`` at ``alpha``, for differences of standard deviation ``sd``."""
    if n < 2 or not np.isfinite(sd):
        return math.nan
    if sd == 0:
        return 0.0
    from statsmodels.stats.power import TTestPower

    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        d = TTestPower().solve_power(effect_size=None, nobs=n, alpha=alpha, power=power, alternative="two-sided")
    return float(d) * sd


def paired(a: dict, b: dict) -> dict:
    """Model a against model b on the subjects both have (subject -> value)."""
    keys = sorted(set(a) & set(b))
    x = np.array([a[k] for k in keys]) - np.array([b[k] for k in keys])
    keep = np.isfinite(x)
    x = x[keep]
    n = len(x)
    if n < 2:
        return {"n": n, "mean": math.nan}
    sd = float(x.std(ddof=1))
    half = float(stats.t.ppf(0.975, n - 1) * sd / math.sqrt(n)) if sd > 0 else 0.0
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        t = stats.ttest_rel(np.array([a[k] for k in keys])[keep], np.array([b[k] for k in keys])[keep])
        w = stats.wilcoxon(x) if np.any(x != 0) else None
    return {"n": n, "mean": float(x.mean()), "sd": sd, "ci95": [float(x.mean() - half), float(x.mean() + half)],
            "t": float(t.statistic) if sd > 0 else math.nan, "df": n - 1,
            "p_t": float(t.pvalue) if sd > 0 else 1.0, "p_wilcoxon": float(w.pvalue) if w is not None else 1.0,
            "higher": int((x > 0).sum()), "lower": int((x < 0).sum()),
            "detectable_80": detectable_difference(sd, n)}


def holm(pvalues: list[float]) -> list[float]:
    from statsmodels.stats.multitest import multipletests

    p = np.asarray(pvalues, dtype=np.float64)
    ok = np.isfinite(p)
    out = np.full(len(p), math.nan)
    if ok.any():
        out[ok] = multipletests(p[ok], alpha=ALPHA, method="holm")[1]
    return out.tolist()


def comparisons(table: dict, pairs: list[tuple[str, str]], metric: str) -> list[dict]:
    """Each (a, b) of ``pairs`` on ``metric``, Holm-corrected over the family; the
    detectable difference is also given at Holm's strictest level (alpha / m)."""
    found = [(a, b) for a, b in pairs if a in table and b in table]
    rows = [{"a": a, "b": b, "metric": metric, **paired(subject_means(table, a, metric), subject_means(table, b, metric))}
            for a, b in found]
    for key in ("p_t", "p_wilcoxon"):
        for r, p in zip(rows, holm([r.get(key, math.nan) for r in rows])):
            r[key + "_holm"] = p
    for r in rows:
        r["detectable_80_holm"] = (detectable_difference(r["sd"], r["n"], ALPHA / max(1, len(rows)))
                                   if r.get("n", 0) >= 2 else math.nan)
    return rows


def run_to_run(table: dict, model: str, metric: str) -> dict:
    """Seed-to-seed spread: sd over seeds of the mean over subjects, and the mean over
    subjects of each subject's sd over seeds."""
    per = table[model][metric]
    seeds = min(len(v) for v in per.values())
    if seeds < 2:
        return {"seeds": seeds, "sd_of_mean": math.nan, "mean_subject_sd": math.nan}
    by_seed = np.array([[v[i] for v in per.values()] for i in range(seeds)])
    return {"seeds": seeds, "sd_of_mean": float(np.nanstd(np.nanmean(by_seed, axis=1), ddof=1)),
            "mean_subject_sd": float(np.nanmean(np.nanstd(by_seed, axis=0, ddof=1)))}


def force_use(held: list[HeldOut], frames, threshold: float = 0.5, boot: int = 1000, seed: int = 0,
              baseline: str | None = "image") -> dict:
    """Per model: look-ok AUC (force-ok vs force-bad), rejection and acceptance at the
    threshold, each a mean over seeds of the pooled held-out frames; against ``baseline``,
    the AUC difference with a 95 % interval from resampling subjects (the same frames on
    both sides)."""
    look_ok = (frames.q_image >= LOOK_OK) & (frames.truth >= 0)
    by_model: dict = {}
    for h in held:
        by_model.setdefault(h.model, {}).setdefault(h.seed_index, []).append(h)
    pooled = {}
    for model, seeds in by_model.items():
        pooled[model] = {}
        for s, hs in seeds.items():
            rows = np.concatenate([h.rows for h in hs])
            p = np.concatenate([h.p_good for h in hs])
            keep = look_ok[rows]
            pooled[model][s] = (rows[keep], p[keep])
    subjects = np.asarray(frames.subject)
    out = {}
    for model, seeds in pooled.items():
        aucs, rej, acc, n_bad, n_ok = [], [], [], 0, 0
        for rows, p in seeds.values():
            good = frames.truth[rows] == 1
            aucs.append(auc(p, good))
            rej.append(float(np.mean(p[~good] < threshold)) if (~good).any() else math.nan)
            acc.append(float(np.mean(p[good] >= threshold)) if good.any() else math.nan)
            n_bad, n_ok = int((~good).sum()), int(good.sum())
        out[model] = {"auc": float(np.nanmean(aucs)), "auc_per_seed": aucs, "rejected": float(np.nanmean(rej)),
                      "accepted": float(np.nanmean(acc)), "n_force_bad": n_bad, "n_force_ok": n_ok, "seeds": len(aucs)}
    if baseline in pooled:
        rng = np.random.default_rng(seed)
        for model in pooled:
            if model == baseline:
                continue
            out[model]["vs_" + baseline] = _auc_difference(pooled[model], pooled[baseline], frames, subjects, rng, boot)
    return out


def _auc_difference(a: dict, b: dict, frames, subjects, rng, boot: int) -> dict:
    seeds = sorted(set(a) & set(b))
    names = np.array(sorted(set(subjects[np.concatenate([a[s][0] for s in seeds])].tolist())), dtype=object)
    # per seed and subject, the positions of its frames in a's and b's pooled arrays
    where = {s: {n: (np.flatnonzero(subjects[a[s][0]] == n), np.flatnonzero(subjects[b[s][0]] == n)) for n in names}
             for s in seeds}

    def diff(chosen) -> float:  # a subject drawn twice counts twice
        values = []
        for s in seeds:
            (ra, pa), (rb, pb) = a[s], b[s]
            ia = np.concatenate([where[s][c][0] for c in chosen])
            ib = np.concatenate([where[s][c][1] for c in chosen])
            values.append(auc(pa[ia], frames.truth[ra[ia]] == 1) - auc(pb[ib], frames.truth[rb[ib]] == 1))
        return float(np.nanmean(values)) if np.isfinite(values).any() else math.nan

    point = diff(names)
    draws = np.array([diff(names[rng.integers(0, len(names), len(names))]) for _ in range(boot)])
    draws = draws[np.isfinite(draws)]
    lo, hi = (np.percentile(draws, [2.5, 97.5]).tolist() if len(draws) else [math.nan, math.nan])
    return {"difference": point, "ci95": [float(lo), float(hi)], "bootstrap": int(len(draws)),
            "subjects": int(len(names))}
