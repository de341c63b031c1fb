"""Generate docs/results.md and its charts (docs/img/ablation.png, docs/img/ablation-box.png) from docs/results.json alone.

    PYTHONPATH=. .venv/bin/python bench/results_doc.py [docs/results.json] [--check]

Every number and every sentence that interprets one is computed here from the results
file: the comparisons paired by held-out subject (bench/results.py computed them with
usdemo.model.ablation_stats: paired t-test at n-1 degrees of freedom and Wilcoxon,
Holm-corrected, 95 % intervals, the difference detectable at 80 % power), the force-use
AUCs and the phantom's ceiling. ``--check`` only compares the existing docs/results.md
with what the file gives (exit 1 on any difference), as tests/model/test_results_doc.py does.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from pathlib import Path

import numpy as np

from _common import ROOT  # noqa: E402  (this checkout's usdemo first on sys.path)

from usdemo.model.ablation import MODEL_INPUTS, MODEL_TITLES, MOVE_OBJECTIVES, PAPER  # noqa: E402

ORDER = ["image", "net1", "net2", "net3", "net4", "net2+ref", "net4+ref",
         *(f"{v}-{o}" for o in MOVE_OBJECTIVES for v in ("net1", "net2", "net3", "net4"))]
CEILING = ["image truth", "image truth, learned", "image truth + wrench"]
METRIC_WORDS = {"balanced_accuracy": "balanced accuracy against the votes",
                "truth_balanced_accuracy": "balanced accuracy against the truth"}


def _nan(v):
    return math.nan if v is None else float(v)


def _models(doc) -> list[str]:
    present = set(doc["per_subject"])
    return [m for m in ORDER if m in present]


def _title(m: str) -> str:
    return MODEL_TITLES.get(m, m)


def _subject_values(table: dict, model: str, metric: str) -> list[float]:
    return [float(np.nanmean(v)) for _, v in sorted(table[model][metric].items())]


def _ms(values) -> str:
    v = np.array([x for x in values if not math.isnan(x)])
    if len(v) == 0:
        return "n/a"
    return f"{v.mean():.3f} ± {v.std(ddof=1):.3f}" if len(v) > 1 else f"{v.mean():.3f}"


def _pts(v: float) -> str:
    return "n/a" if v is None or math.isnan(v) else f"{100 * v:+.1f}"


def _p(v) -> str:
    v = _nan(v)
    return "n/a" if math.isnan(v) else (f"{v:.3f}" if v >= 0.001 else f"{v:.1e}")


def significant(c: dict) -> bool:
    """Both tests below 5 % after Holm's correction over the family."""
    return _nan(c.get("p_t_holm")) < 0.05 and _nan(c.get("p_wilcoxon_holm")) < 0.05


def sentence(c: dict) -> str:
    """One computed sentence for one comparison."""
    what = METRIC_WORDS[c["metric"]]
    lo, hi = c["ci95"]
    head = (f"- {_title(c['a'])} vs {_title(c['b'])}, {what}: {_pts(c['mean'])} points (95 % CI {_pts(lo)} to "
            f"{_pts(hi)}; higher on {c['higher']} of {c['n']} subjects, lower on {c['lower']}); paired t({c['df']}) = "
            f"{_nan(c['t']):.2f}, p = {_p(c['p_t'])} (Holm {_p(c['p_t_holm'])}); Wilcoxon p = {_p(c['p_wilcoxon'])} "
            f"(Holm {_p(c['p_wilcoxon_holm'])}). ")
    if significant(c):
        return head + f"{'Higher' if c['mean'] > 0 else 'Lower'}, significant after Holm's correction by both tests."
    return head + (f"Not significant after Holm's correction; with this sd of the differences ({100 * c['sd']:.1f} points) "
                   f"the design detects {100 * c['detectable_80']:.1f} points at 80 % power "
                   f"({100 * c['detectable_80_holm']:.1f} at Holm's strictest level).")


def chart(doc, path: Path) -> Path:
    from usdemo.model.chart import bar_chart

    models = _models(doc)
    table = doc["per_subject"]
    series = {}
    for label, metric in (("balanced acc. (votes)", "balanced_accuracy"), ("balanced acc. (truth)", "truth_balanced_accuracy")):
        vals = [np.array(_subject_values(table, m, metric)) for m in models]
        series[label] = ([float(np.nanmean(v)) for v in vals], [float(np.nanstd(v, ddof=1)) for v in vals])
    fu = doc["force_use"]
    series["look-ok AUC (force)"] = ([fu[m]["auc"] for m in models],
                                     [float(np.nanstd(fu[m]["auc_per_seed"], ddof=1)) if len(fu[m]["auc_per_seed"]) > 1
                                      else 0.0 for m in models])
    t = doc["training"]
    title = (f"{t['backbone']} {t['image_size']}px, {t['folds']}-fold by subject, {t['seeds']} seeds: "
             f"mean +- sd over subjects (AUC: over seeds)")
    return bar_chart([_title(m) for m in models], series, path, title=title, ylabel="balanced accuracy / AUC")


def box(doc, path: Path) -> Path:
    from usdemo.model.chart import box_chart

    models = _models(doc)
    table = doc["per_subject"]
    values = [_subject_values(table, m, "balanced_accuracy") for m in models]
    refs = [PAPER.get(m, {}).get("val_accuracy") for m in models]
    t = doc["training"]
    n = len(values[0]) if values else 0
    title = f"Held-out balanced accuracy (votes), {n} subjects, each the mean of {t['seeds']} seeds"
    return box_chart([_title(m) for m in models], values, path, title=title, references=refs,
                     reference_label="paper: validation accuracy (its own split)", y_range=(0.3, 1.0))


def _branch(t: dict) -> str:
    scale, init = t.get("branch_lr_scale", 1.0), t.get("branch_init", 0.0)
    if (scale, init) == (1.0, 0.0):
        return ("The joint head's pose/force columns start at zero and the pose/force branch trains at the same rate as "
                "the image (`--branch-lr-scale 1 --branch-init 0`: the scheme before the branch had its own rate).")
    return (f"The joint head's pose/force columns start at {init:g} x their own init and the pose/force branch and head "
            f"train at {scale:g} x the learning rate (`--branch-lr-scale {scale:g} --branch-init {init:g}`).")


def _minutes(seconds) -> str:
    return f"{_nan(seconds) / 60:.1f} min"


def markdown(doc) -> str:
    models = _models(doc)
    table = doc["per_subject"]
    sim, t, subj = doc["simulation"], doc["training"], doc["subjects"]
    good = np.array([s["good_truth"] for s in subj.values()])
    good_m = np.array([s["good_merged"] for s in subj.values()])
    frames = np.array([s["frames"] for s in subj.values()])
    fob = np.array([s["force_only_bad"] for s in subj.values()])
    agree = np.array([s["merged_agrees_with_truth"] for s in subj.values()])
    n_subj = len(next(iter(table[models[0]]["balanced_accuracy"].values()), [])) if models else 0
    n_pairs = len(table[models[0]]["balanced_accuracy"]) if models else 0
    tim = doc.get("timings", {})
    commits = doc.get("trained_by_commits", [])
    opened = doc.get("opened_by_commits", [])
    lines = [
        "# Results: the ablation on the phantom",
        "",
        "<!-- Generated by bench/results_doc.py from docs/results.json; do not edit by hand. -->",
        "",
        f"Generated from `docs/results.json`: commit `{doc['commit'][:12]}`{' (with uncommitted changes)' if doc['dirty'] else ''}, "
        f"phantom `{doc['phantom_version']}`, usdemo {doc['usdemo_version']}, torch {doc['torch_version']}, "
        f"{doc['threads']} CPU thread(s) per process, {doc.get('jobs', 1)} process(es). "
        f"Models trained by: {', '.join(commits) or 'n/a'}"
        + (f" (the runs of this script on the folder, training or reading back, were at commits "
           f"{', '.join(f'`{c[:12]}`' for c in opened)})" if opened and any(c.startswith("unrecorded") for c in commits)
           else "")
        + ". "
        f"Time: simulation {_minutes(tim.get('simulate_s'))}, training {_minutes(tim.get('ablation_s'))} "
        f"(the models' own times add up to {_minutes(t.get('model_seconds_sum'))}), statistics "
        f"{_minutes(tim.get('statistics_s'))}; {_minutes(doc['elapsed_s'])} in all for this run"
        + (" (models trained by an earlier run were read back)" if _nan(tim.get("ablation_s")) < 0.5 * _nan(t.get("model_seconds_sum")) / max(1, doc.get("jobs", 1)) else "")
        + ". Commands:",
        "",
        "```",
        doc["commands"]["results"],
        "# the study it simulates (and caches, keyed on the phantom version):",
        doc["commands"]["study"],
        "# this page and the charts:",
        doc["commands"]["doc"],
        "```",
        "",
        "## Set-up",
        "",
        f"- **Data**: {len(subj)} simulated subjects (`usdemo simulate-study`), {sim['seconds']:g} s each at "
        f"{sim['video_fps']:g} fps: {int(frames.sum())} labelled frames. Good by the phantom's truth: "
        f"{float((good * frames).sum() / frames.sum()):.1%} overall, {good.min():.1%} to {good.max():.1%} per subject "
        f"(the paper: 37.8%). Good by the annotators' merged votes: {float((good_m * frames).sum() / frames.sum()):.1%}; "
        f"the merged votes agree with the truth on {float((agree * frames).sum() / frames.sum()):.1%} of frames.",
        f"- Frames that look acceptable (view and coupling) but are unacceptable by force (compression or shear): "
        f"{float((fob * frames).sum() / frames.sum()):.1%} of all frames ({fob.min():.1%} to {fob.max():.1%} per subject).",
        f"- **Labels**: the models learn from the annotators' merged votes (`labels={t['labels']}`); every held-out "
        "subject is scored against those votes and against the phantom's truth.",
        f"- **Split**: grouped {t['folds']}-fold by subject, so every subject is held out exactly once; in each fold "
        f"{t['val_share_of_training_subjects']:.0%} of the training subjects are set aside as validation, and each "
        "model's checkpoint is the epoch with the best validation "
        + ("move ranking (how often two demonstrated moves from one image are ranked as their labels are; "
           "`--select ranking`), then balanced accuracy" if t.get("select") == "ranking" else "balanced accuracy")
        + (f", with early stopping after {t['patience']} epochs without a better one" if t.get("patience") else "")
        + ". The test subjects are scored once.",
        f"- **Models** ({', '.join(_title(m) for m in models)}, as the paper defines Net1-Net4): the CPU preset "
        f"(`--backbone {t['backbone']}`, {t['image_size']}x{t['image_size']}, from scratch). Per fold and seed one "
        f"image-only classifier is trained {t['warm_start_epochs']} epoch(s) (the paper's warm start); every model "
        f"then starts from it and trains {t['epochs']} more epoch(s): Net1-Net4 jointly, the image-only model alone, "
        "so every model has the same budget, and each may keep its start (epoch 0 is a checkpoint validation may "
        f"choose). SGD lr {t['lr']:g}, momentum {t['momentum']:g}, batch {t['batch_size']}; {t['seeds']} seeds per fold. "
        + _branch(t),
        f"- **Pairing**: each model's figure for a subject is the mean over its {n_subj} seeds; models are compared on "
        f"the {n_pairs} subjects (pairs), never on folds.",
        "",
        f"## Ablation: {n_pairs} held-out subjects, {t['seeds']} seeds each",
        "",
        "Mean ± sd over subjects of the seed-averaged figure; run-to-run sd: the sd over seeds of the mean over "
        "subjects, and (in brackets) the mean over subjects of each subject's sd over seeds.",
        "",
        "| model | inputs | balanced acc. (votes) | balanced acc. (truth) | accuracy (votes) | run-to-run sd (votes) "
        "| epoch 0 kept | train accuracy |",
        "|---|---|---|---|---|---|---|---|",
    ]
    rows = [r for r in doc["rows"] if r.get("chosen_on") != "random"]
    for m in models:
        rr = doc["run_to_run"][m]["balanced_accuracy"]
        mine = [r for r in rows if r["model"] == m]
        kept = sum(1 for r in mine if int(r["best_epoch"]) == 0)
        lines.append(f"| {_title(m)} | {MODEL_INPUTS[m]} | {_ms(_subject_values(table, m, 'balanced_accuracy'))} | "
                     f"{_ms(_subject_values(table, m, 'truth_balanced_accuracy'))} | "
                     f"{_ms(_subject_values(table, m, 'accuracy'))} | {_nan(rr['sd_of_mean']):.3f} "
                     f"({_nan(rr['mean_subject_sd']):.3f}) | {kept} of {len(mine)} | "
                     f"{_ms([_nan(r['train_accuracy']) for r in mine])} |")
    lines += ["", "![Held-out balanced accuracy per subject, one box per model, the paper's bars beside]"
              "(img/ablation-box.png)", "", "![Means over subjects](img/ablation.png)", "",
              "## Comparisons, paired by held-out subject", "",
              "Each variant against image-only, and Net4 against Net1-Net3: a family of "
              f"{len(doc['comparisons']['balanced_accuracy'])} comparisons per metric, Holm-corrected. 'Detectable' "
              "is the smallest mean difference a paired t-test on these pairs finds with 80 % power at 5 % (two-sided), "
              "given the measured sd of the differences.", "",
              "| comparison | metric | difference (points) | 95 % CI | p (t) | Holm | p (Wilcoxon) | Holm | detectable (80 %) |",
              "|---|---|---|---|---|---|---|---|---|"]
    for metric in ("balanced_accuracy", "truth_balanced_accuracy"):
        for c in doc["comparisons"][metric]:
            lo, hi = c["ci95"]
            lines.append(f"| {_title(c['a'])} - {_title(c['b'])} | {'votes' if metric == 'balanced_accuracy' else 'truth'} "
                         f"| {_pts(c['mean'])} | {_pts(lo)} to {_pts(hi)} | {_p(c['p_t'])} | {_p(c['p_t_holm'])} | "
                         f"{_p(c['p_wilcoxon'])} | {_p(c['p_wilcoxon_holm'])} | {100 * _nan(c['detectable_80']):.1f} |")
    lines += ["", "### What the comparisons say", ""]
    lines += [sentence(c) for c in doc["comparisons"]["balanced_accuracy"]]
    net4 = [c for c in doc["comparisons"]["balanced_accuracy"] if c["a"] == "net4" and c["b"] != "image"]
    if net4:
        beats = [c for c in net4 if significant(c) and c["mean"] > 0]
        worse = [c for c in net4 if significant(c) and c["mean"] < 0]
        lines += ["", "**The paper's question, does Net4 beat Net1-Net3?** " + (
            f"Net4 is significantly above {', '.join(_title(c['b']) for c in beats)}" if beats else
            "Net4 is significantly above none of them")
            + (f", significantly below {', '.join(_title(c['b']) for c in worse)}" if worse else "")
            + f" (Holm over the family; smallest detectable difference in these {len(net4)} comparisons "
            f"{100 * min(_nan(c['detectable_80']) for c in net4):.1f} to {100 * max(_nan(c['detectable_80']) for c in net4):.1f} points)."]
    lines += sensitivity_section(doc, models)
    lines += force_section(doc, models)
    lines += ceiling_section(doc)
    lines += targets(doc, models)
    lines += ["", "## Beside the paper", "",
              "Deng et al. (2021) report, for their VGG-16 (ImageNet) models on 5995 real frames of 5 volunteers "
              "(split not stated; each model trained 5 times, shown as a histogram):", "",
              "| model | train accuracy | validation accuracy |", "|---|---|---|"]
    names = {"image": "image-only VGG-16 classifier", "net4": "full model (Net4 here)"}
    for m, v in PAPER.items():
        lines.append(f"| {names.get(m, MODEL_TITLES[m])} | {v['train_accuracy']:.4f} | {v['val_accuracy']:.4f} |")
    lines += ["", "The figures above come from simulated images, a much smaller network and fewer epochs, on "
              "subjects the models never saw: they are not comparable one to one. What the phantom makes of force "
              "is set out in docs/phantom.md; whether force helps on real scans is a question for real data.", ""]
    return "\n".join(lines)


SENSITIVITY_TARGET = 1 / 3  # issue's target: moving (P, F) by the bound moves the logit by >= a third of its spread


def sensitivity_section(doc, models) -> list[str]:
    """Per model: each run's pose/force sensitivity over its logit spread (usdemo.model.sensitivity)."""
    ratios = {}
    for r in doc["rows"]:
        if r.get("sensitivity") is not None and r.get("sensitivity_spread"):
            ratios.setdefault(r["model"], []).append(r["sensitivity"] / r["sensitivity_spread"])
    shown = [m for m in models if m in ratios]
    if not shown:
        return []
    lines = ["", "## Does Q depend on pose and force?", "",
             "Each run's pose/force sensitivity (usdemo.model.sensitivity, recorded with the run): the mean |change of "
             "the logit| when only (P, F) moves within the guidance bound, over the spread of the logit across the "
             "validation frames. Guidance refuses a run below 0.05; the target for every published run is at least "
             f"{SENSITIVITY_TARGET:.2f}.", "",
             "| model | runs | median ratio | range | runs >= 1/3 | every run >= 1/3 |", "|---|---|---|---|---|---|"]
    for m in shown:
        v = np.array(ratios[m])
        ok = int((v >= SENSITIVITY_TARGET).sum())
        lines.append(f"| {_title(m)} | {len(v)} | {np.median(v):.2f} | {v.min():.2f} to {v.max():.2f} | {ok} | "
                     f"{'**met**' if ok == len(v) else '**missed**'} |")
    return lines


def force_section(doc, models) -> list[str]:
    fu = doc["force_use"]
    ceil = doc.get("ceiling", {}).get("force_use", {})
    any_model = fu[models[0]]
    lines = ["", "## Force use, measured directly", "",
             f"Among the held-out frames that look acceptable (the phantom's image part of q* >= 0.5: "
             f"{any_model['n_force_ok'] + any_model['n_force_bad']} frames, {any_model['n_force_bad']} of them bad by force), "
             "the ROC-AUC with which p_good separates the good ones from the force-bad ones (0.5: force is not used), "
             "and at the threshold the share of force-bad frames rejected and of force-ok frames accepted. Mean over "
             "seeds of the pooled held-out frames; the difference to image-only with a 95 % interval from resampling "
             "subjects.", "",
             "| model | look-ok AUC | vs image-only | force-bad rejected | force-ok accepted |", "|---|---|---|---|---|"]
    for m in models:
        f = fu[m]
        vs = f.get("vs_image")
        cell = (f"{_pts(vs['difference'])} points ({_pts(vs['ci95'][0])} to {_pts(vs['ci95'][1])})" if vs else "-")
        lines.append(f"| {_title(m)} | {f['auc']:.3f} | {cell} | {f['rejected']:.1%} | {f['accepted']:.1%} |")
    for name in CEILING:
        if name in ceil:
            f = ceil[name]
            lines.append(f"| ceiling: {name} | {f['auc']:.3f} | - | {f['rejected']:.1%} | {f['accepted']:.1%} |")
    for m in ("net2", "net4"):
        if m in fu and fu[m].get("vs_image"):
            vs = fu[m]["vs_image"]
            lo, hi = vs["ci95"]
            verdict = ("above image-only (the interval excludes 0)" if lo > 0 else
                       "below image-only (the interval excludes 0)" if hi < 0 else "not distinguishable from image-only")
            top = ceil.get("image truth + wrench", {}).get("auc")
            lines.append("")
            lines.append(f"- {_title(m)}'s look-ok AUC {fu[m]['auc']:.3f} is {verdict}: {_pts(vs['difference'])} points, "
                         f"95 % CI {_pts(lo)} to {_pts(hi)}"
                         + (f"; the ceiling with the wrench reaches {top:.3f}." if top is not None else "."))
    return lines


def ceiling_section(doc) -> list[str]:
    c = doc.get("ceiling")
    if not c:
        return []
    table = c["per_subject"]
    lines = ["", "## The phantom's ceiling", "",
             "Predictors that read the phantom's image truth (q_image: the view and the coupling, what a perfect "
             "image reader knows), on the same folds and subjects, scored the same way: `image truth` is p_good = "
             "q_image; `image truth, learned` a gradient-boosted classifier (scikit-learn) on q_image alone, trained on "
             "each fold's training subjects and votes; `image truth + wrench` the same on q_image and the measured "
             "wrench. The difference between the last two is what the wrench can add to a perfect image.", "",
             "| predictor | balanced acc. (votes) | balanced acc. (truth) |", "|---|---|---|"]
    for name in CEILING:
        if name in table:
            lines.append(f"| {name} | {_ms(_subject_values(table, name, 'balanced_accuracy'))} | "
                         f"{_ms(_subject_values(table, name, 'truth_balanced_accuracy'))} |")
    lines.append("")
    for metric in ("balanced_accuracy", "truth_balanced_accuracy"):
        for comp in c["comparisons"][metric]:
            lines.append(sentence(comp))
    return lines


def targets(doc, models) -> list[str]:
    table = doc["per_subject"]
    ceil = doc.get("ceiling", {})
    lines = ["", "## Read against the ceiling", ""]
    if ceil:
        gain = next((x for x in ceil["comparisons"]["balanced_accuracy"] if x["a"] == "image truth + wrench"), None)
        tops = {n: float(np.nanmean(_subject_values(ceil["per_subject"], n, "balanced_accuracy")))
                for n in CEILING if n in ceil["per_subject"]}
        top_name = max(tops, key=tops.get)
        best = max(models, key=lambda m: np.nanmean(_subject_values(table, m, "balanced_accuracy")))
        best_v = float(np.nanmean(_subject_values(table, best, "balanced_accuracy")))
        lines.append(f"- The best model here, {_title(best)}, reaches {best_v:.3f} balanced accuracy against the votes; the "
                     f"best of the ceiling's predictors ({top_name}) reaches {tops[top_name]:.3f}, so "
                     f"{100 * (tops[top_name] - best_v):.1f} points are left to the image model and the force branch together.")
        if gain is not None:
            lo, hi = gain["ci95"]
            lines.append(f"- What force can add on this phantom: {_pts(gain['mean'])} points of balanced accuracy against "
                         f"the votes (95 % CI {_pts(lo)} to {_pts(hi)}) for a learner that already reads the image "
                         "perfectly; a target of gain from force above that cannot be met by any model.")
    return lines


def render(json_path, docs: Path | None = None) -> tuple[Path, Path]:
    json_path = Path(json_path)
    doc = json.loads(json_path.read_text())
    docs = docs or json_path.parent
    (docs / "img").mkdir(parents=True, exist_ok=True)
    png = chart(doc, docs / "img" / "ablation.png")
    box(doc, docs / "img" / "ablation-box.png")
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
