"""Generate docs/results.md and docs/img/ablation.png from docs/results.json alone.

    PYTHONPATH=. .venv/bin/python bench/results_doc.py [docs/results.json] [--check]

Every number and every sentence that interprets one is computed here from the rows
of the results file (paired differences over the folds, paired t-test at n-1 degrees
of freedom, Wilcoxon signed-rank test, 95% confidence intervals; scipy.stats).
``--check`` only compares the existing docs/results.md with what the file gives
(exit 1 on any difference), as tests/model/test_results_doc.py does.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from pathlib import Path

import numpy as np
from scipy import stats

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from usdemo.model.ablation import MODEL_INPUTS, MODEL_TITLES, PAPER  # noqa: E402

TARGET_GAIN = 0.03  # issue 10: Net2/Net4 above image-only by >= 3 points of balanced accuracy
TARGET_P = 0.05
TARGET_REJECT_NET = 0.70  # share of look-ok force-bad frames that Net2/Net4 must reject
TARGET_REJECT_IMAGE = 0.30  # ... and that the image-only model may reject at most


def _nan(v):
    return math.nan if v is None else float(v)


def _fold_rows(doc):
    return [r for r in doc["rows"] if r.get("chosen_on") != "random"]


def _models(rows):
    order = ["image", "net1", "net2", "net3", "net4", "net2+ref", "net4+ref"]
    present = {r["model"] for r in rows}
    return [m for m in order if m in present]


def _values(rows, model, metric) -> dict:
    return {r["run"]: _nan(r[metric]) for r in rows if r["model"] == model}


def _ms(values) -> str:
    v = np.array([x for x in values if not math.isnan(x)])
    if len(v) == 0:
        return "n/a"
    return f"{v.mean():.3f} ± {v.std(ddof=1):.3f}" if len(v) > 1 else f"{v.mean():.3f}"


def paired(rows, a: str, b: str, metric: str) -> dict | None:
    """a minus b over the folds both ran: mean, 95% CI, paired t-test (df n-1), Wilcoxon."""
    va, vb = _values(rows, a, metric), _values(rows, b, metric)
    runs = sorted(k for k in va if k in vb and not (math.isnan(va[k]) or math.isnan(vb[k])))
    d = np.array([va[k] - vb[k] for k in runs])
    if len(d) < 2:
        return None
    n, df = len(d), len(d) - 1
    mean, sd = float(d.mean()), float(d.std(ddof=1))
    half = float(stats.t.ppf(0.975, df) * sd / math.sqrt(n))
    if sd == 0:
        t_stat, p_t = (math.inf if mean else math.nan), (0.0 if mean else 1.0)
    else:
        res = stats.ttest_rel([va[k] for k in runs], [vb[k] for k in runs])
        t_stat, p_t = float(res.statistic), float(res.pvalue)
    nonzero = d[d != 0]
    p_w = float(stats.wilcoxon(nonzero).pvalue) if len(nonzero) >= 1 else 1.0
    return {"a": a, "b": b, "metric": metric, "n": n, "df": df, "mean": mean, "sd": sd, "ci": (mean - half, mean + half),
            "t": t_stat, "p_t": p_t, "p_w": p_w, "wins": int((d > 0).sum())}


def _sentence(c: dict, what: str) -> str:
    direction = "higher" if c["mean"] > 0 else "lower"
    signif = (f"significant at the 5% level (paired t-test, t({c['df']}) = {c['t']:.2f}, p = {c['p_t']:.3f})"
              if c["p_t"] < TARGET_P else
              f"not significant at the 5% level (paired t-test, t({c['df']}) = {c['t']:.2f}, p = {c['p_t']:.3f})")
    return (f"- {MODEL_TITLES[c['a']]} vs {MODEL_TITLES[c['b']]}, {what}: {c['mean']:+.3f} "
            f"(95% CI {c['ci'][0]:+.3f} to {c['ci'][1]:+.3f}; {direction} in {c['wins'] if c['mean'] > 0 else c['n'] - c['wins']} "
            f"of {c['n']} folds), {signif}; Wilcoxon signed-rank p = {c['p_w']:.3f}"
            + (f" (with {c['n']} folds the smallest two-sided Wilcoxon p is {2 / 2 ** c['n']:.3f})." if c["n"] < 7 else "."))


def chart(doc, path: Path) -> Path:
    from usdemo.model.chart import bar_chart

    rows = _fold_rows(doc)
    models = _models(rows)
    series = {}
    for label, metric in (("balanced acc. (votes)", "val_balanced_accuracy"),
                          ("balanced acc. (truth)", "truth_balanced_accuracy"),
                          ("look-ok force-bad rejected", "force_only_bad_rejected")):
        means, sds = [], []
        for m in models:
            v = np.array([x for x in _values(rows, m, metric).values() if not math.isnan(x)])
            means.append(float(v.mean()) if len(v) else math.nan)
            sds.append(float(v.std(ddof=1)) if len(v) > 1 else 0.0)
        series[label] = (means, sds)
    folds = len({r["run"] for r in rows})
    t = doc["training"]
    title = f"{t['backbone']} {t['image_size']}px, {folds}-fold by subject: mean +- sd over folds"
    return bar_chart([MODEL_TITLES[m] for m in models], series, path, title=title)


def markdown(doc) -> str:
    rows = _fold_rows(doc)
    models = _models(rows)
    folds = sorted({r["run"] for r in rows})
    sim, t, subj = doc["simulation"], doc["training"], doc["subjects"]
    good = np.array([s["good_truth"] for s in subj.values()])
    good_m = np.array([s["good_merged"] for s in subj.values()])
    frames = np.array([s["frames"] for s in subj.values()])
    fob = np.array([s["force_only_bad"] for s in subj.values()])
    agree = np.array([s["merged_agrees_with_truth"] for s in subj.values()])
    overall_good = float((good * frames).sum() / frames.sum())
    overall_fob = float((fob * frames).sum() / frames.sum())
    lines = [
        "# Results: the ablation on the phantom",
        "",
        "<!-- Generated by bench/results_doc.py from docs/results.json; do not edit by hand. -->",
        "",
        f"Generated from `docs/results.json`: commit `{doc['commit'][:12]}`{' (with uncommitted changes)' if doc['dirty'] else ''}, "
        f"phantom `{doc['phantom_version']}`, usdemo {doc['usdemo_version']}, torch {doc['torch_version']}, "
        f"{doc['threads']} CPU thread(s), {doc['elapsed_s'] / 60:.1f} min. Commands:",
        "",
        "```",
        doc["commands"]["results"],
        "# the study it simulates (and caches, keyed on the phantom version):",
        doc["commands"]["study"],
        "# this page and the chart:",
        doc["commands"]["doc"],
        "```",
        "",
        "## Set-up",
        "",
        f"- **Data**: {len(subj)} simulated subjects (`usdemo simulate-study`), {sim['seconds']:g} s each at "
        f"{sim['video_fps']:g} fps: {int(frames.sum())} labelled frames. Good by the phantom's truth: "
        f"{overall_good:.1%} overall, {good.min():.1%} to {good.max():.1%} per subject "
        f"({int(((good >= 0.30) & (good <= 0.45)).sum())} of {len(good)} subjects inside 30-45%; the paper: 37.8%). "
        f"Good by the annotators' merged votes: {float((good_m * frames).sum() / frames.sum()):.1%}; the merged votes agree "
        f"with the truth on {float((agree * frames).sum() / frames.sum()):.1%} of frames.",
        f"- Frames that look acceptable (view and coupling) but are unacceptable by force (compression or shear): "
        f"{overall_fob:.1%} of all frames ({fob.min():.1%} to {fob.max():.1%} per subject).",
        f"- **Labels**: the models learn from the annotators' merged votes (`labels={t['labels']}`); every test "
        "fold is scored against those votes and against the phantom's truth.",
        f"- **Split**: grouped {t['folds']}-fold by subject. In each fold the fold's subjects are the test set, "
        f"scored once; {t['val_share_of_training_subjects']:.0%} of the training subjects are set aside as validation, "
        "and each model's checkpoint is the epoch with the best validation balanced accuracy.",
        f"- **Models**: the CPU preset (`--backbone {t['backbone']}`, {t['image_size']}x{t['image_size']}, from scratch); "
        f"per fold an image-only classifier trained {t['warm_start_epochs']} epoch(s), whose chosen checkpoint warm-starts "
        f"each of {', '.join(MODEL_TITLES[m] for m in models if m != 'image')} for {t['epochs']} epoch(s); SGD lr {t['lr']:g}, "
        f"momentum {t['momentum']:g}, batch {t['batch_size']}. \"+ ref\" adds Fz over the recording's causal force "
        "reference (median Fz of the two seconds after the first second of stable contact) as a force input.",
        "",
        f"## Ablation: mean ± sd over {len(folds)} folds (test subjects)",
        "",
        "| model | inputs | balanced acc. (votes) | accuracy (votes) | ROC-AUC (votes) | balanced acc. (truth) "
        "| look-ok force-bad rejected | train accuracy |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for m in models:
        cells = [_ms(_values(rows, m, k).values()) for k in ("val_balanced_accuracy", "val_accuracy", "val_roc_auc",
                                                             "truth_balanced_accuracy", "force_only_bad_rejected",
                                                             "train_accuracy")]
        lines.append(f"| {MODEL_TITLES[m]} | {MODEL_INPUTS[m]} | " + " | ".join(cells) + " |")
    lines += ["", "![Ablation bar chart](img/ablation.png)", "", "## What the folds say", ""]
    checks = []
    for m in [x for x in models if x != "image"]:
        for metric, what in (("val_balanced_accuracy", "test balanced accuracy against the votes"),
                             ("truth_balanced_accuracy", "test balanced accuracy against the truth")):
            c = paired(rows, m, "image", metric)
            if c is not None:
                lines.append(_sentence(c, what))
                checks.append(c)
    c = paired(rows, "net4+ref", "net4", "val_balanced_accuracy") if {"net4", "net4+ref"} <= set(models) else None
    if c is not None:
        lines.append(_sentence(c, "test balanced accuracy against the votes"))
    lines += ["", "## Targets", ""]
    for m in ("net2", "net4"):
        c = next((x for x in checks if x["a"] == m and x["metric"] == "val_balanced_accuracy"), None)
        if c is None:
            continue
        met = c["mean"] >= TARGET_GAIN and c["p_t"] < TARGET_P and c["mean"] > 0
        lines.append(f"- {MODEL_TITLES[m]} above image-only by >= {TARGET_GAIN * 100:.0f} points with p < {TARGET_P}: "
                     f"{'met' if met else 'missed'} ({c['mean'] * 100:+.1f} points, p = {c['p_t']:.3f}).")
    reject = {m: np.nanmean(list(_values(rows, m, "force_only_bad_rejected").values())) for m in models}
    for m in ("net2", "net4"):
        if m in reject:
            lines.append(f"- {MODEL_TITLES[m]} rejects >= {TARGET_REJECT_NET:.0%} of the look-ok force-bad test frames: "
                         f"{'met' if reject[m] >= TARGET_REJECT_NET else 'missed'} ({reject[m]:.1%}).")
    if "image" in reject:
        lines.append(f"- The image-only model rejects <= {TARGET_REJECT_IMAGE:.0%} of them: "
                     f"{'met' if reject['image'] <= TARGET_REJECT_IMAGE else 'missed'} ({reject['image']:.1%}).")
    leaky = [r for r in doc["rows"] if r.get("chosen_on") == "random"]
    if leaky:
        lines += ["", "## Beside: a random frame split (leaky)", "",
                  "One run on a random 20% of the frames as validation, the rest for training: neighbouring, "
                  "nearly identical frames of the same subjects fall on both sides, which is what the paper's "
                  "unstated split may have measured. Not comparable with the folds above.", "",
                  "| model | balanced acc. (votes) | accuracy (votes) | balanced acc. (truth) |", "|---|---|---|---|"]
        for r in leaky:
            lines.append(f"| {MODEL_TITLES[r['model']]} (leaky) | {_nan(r['val_balanced_accuracy']):.3f} | "
                         f"{_nan(r['val_accuracy']):.3f} | {_nan(r['truth_balanced_accuracy']):.3f} |")
        for m in [x for x in ("net2", "net4") if x in {r["model"] for r in leaky}]:
            img = next((r for r in leaky if r["model"] == "image"), None)
            mine = next(r for r in leaky if r["model"] == m)
            if img is not None:
                gap = _nan(mine["val_balanced_accuracy"]) - _nan(img["val_balanced_accuracy"])
                fold_mean = np.nanmean(list(_values(rows, m, "val_balanced_accuracy").values()))
                lines.append("")
                lines.append(f"- {MODEL_TITLES[m]} on the leaky split: {_nan(mine['val_balanced_accuracy']):.3f}, "
                             f"{_nan(mine['val_balanced_accuracy']) - fold_mean:+.3f} against its mean over the "
                             f"subject folds; {gap:+.3f} against the image-only model on the same split.")
    lines += ["", "## Beside the paper", "",
              "Deng et al. (2021) report, for their VGG-16 (ImageNet) models on 5995 real frames of 5 volunteers "
              "(split not stated):", "", "| model | train accuracy | validation accuracy |", "|---|---|---|"]
    names = {"image": "image-only VGG-16 classifier", "net4": "full model (Net4 here)"}
    for m, v in PAPER.items():
        lines.append(f"| {names.get(m, MODEL_TITLES[m])} | {v['train_accuracy']:.4f} | {v['val_accuracy']:.4f} |")
    lines += ["", "The figures above come from simulated images, a much smaller network and fewer epochs, on "
              "subjects the models never saw: they are not comparable one to one. What the phantom makes of force "
              "is set out in docs/phantom.md; whether force helps on real scans is a question for real data.", ""]
    return "\n".join(lines)


def render(json_path, docs: Path | None = None) -> tuple[Path, Path]:
    json_path = Path(json_path)
    doc = json.loads(json_path.read_text())
    docs = docs or json_path.parent
    (docs / "img").mkdir(parents=True, exist_ok=True)
    png = chart(doc, docs / "img" / "ablation.png")
    md = docs / "results.md"
    md.write_text(markdown(doc))
    return md, png


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("json", nargs="?", type=Path, default=ROOT / "docs" / "results.json")
    ap.add_argument("--check", action="store_true", help="compare docs/results.md with the file; write nothing")
    args = ap.parse_args()
    if args.check:
        expected = markdown(json.loads(args.json.read_text()))
        actual = (args.json.parent / "results.md").read_text()
        if expected != actual:
            print("docs/results.md does not match docs/results.json: run bench/results_doc.py", file=sys.stderr)
            return 1
        print("docs/results.md matches docs/results.json")
        return 0
    md, png = render(args.json)
    print(f"wrote {md} and {png}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
