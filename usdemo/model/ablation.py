"""The paper's ablation: Net1-Net4 and the image-only classifier, by subject, several seeds.

Grouped k-fold by subject (default 5 folds; ``scheme="loso"``: leave one subject out):
in fold r the fold's subjects are the *test* set, scored once at the end; a share of
the *training* subjects is set aside as validation, and each model's checkpoint is the
epoch with the best balanced accuracy there, so the test figure is not a maximum over
epochs. Per fold and seed one image-only classifier is trained (the warm start, as in
the paper); every model of that fold and seed then starts from it and gets the same
further ``epochs``: Net1-Net4 train jointly, the image-only model goes on training
alone, so all have one budget, and each may fall back on its start (epoch 0 is a
checkpoint validation may choose). Every model's test predictions are kept per frame
(``test_scores.npz``), so the figures can be paired by held-out subject
(:mod:`usdemo.model.ablation_stats`). Each model's outputs are kept in its folder: a
stopped ablation goes on where it stopped with ``resume=True``. ``random_split`` adds
one run on a random frame split, reported beside and flagged leaky.
"""

from __future__ import annotations

import csv
import dataclasses
import json
import math
import time
from pathlib import Path

import numpy as np

from usdemo.errors import ConfigError
from usdemo.model.chart import bar_chart
from usdemo.model.config import TrainConfig
from usdemo.model.metrics import jsonable
from usdemo.model.network import IMAGE_ONLY, OBJECTIVES, VARIANTS
from usdemo.model.progress import Progress
from usdemo.model.splits import kfold_with_validation, leave_one_subject_out, subject_split
from usdemo.model.train import fit, prepare_data

REFERENCE_SUFFIX = "+ref"  # a variant with the causal force reference as an extra force input
SCHEMES = ("kfold", "loso")

MODEL_INPUTS = {IMAGE_ONLY: "S", "net1": "S + P", "net2": "S + F", "net3": "S, P, F (parallel MLPs)", "net4": "S + [P, F]",
                "net2+ref": "S + [F, Fz/ref]", "net4+ref": "S + [P, F, Fz/ref]"}
MODEL_TITLES = {IMAGE_ONLY: "image only", "net1": "Net1", "net2": "Net2", "net3": "Net3", "net4": "Net4",
                "net2+ref": "Net2 + ref", "net4+ref": "Net4 + ref"}
# A variant trained with another objective than the paper's is named variant-objective (net4-move):
# its inputs are the state now and a move to the candidate (usdemo.model.network.OBJECTIVES).
MOVE_OBJECTIVES = tuple(o for o in OBJECTIVES if o != "paper")
for _v in VARIANTS:
    for _o in MOVE_OBJECTIVES:
        MODEL_INPUTS[f"{_v}-{_o}"] = f"S, (P, F) now + move ({MODEL_INPUTS[_v]})"
        MODEL_TITLES[f"{_v}-{_o}"] = f"{MODEL_TITLES[_v]} {_o}"
ALL_MODELS = (IMAGE_ONLY, *VARIANTS, *(v + REFERENCE_SUFFIX for v in VARIANTS),
              *(f"{v}-{o}" for o in MOVE_OBJECTIVES for v in VARIANTS))
# Per model and fold: train accuracy of the chosen epoch, the test subjects' metrics against
# the training labels ("val_" kept for the CLI's columns: the held-out figures), against
# the truth, and the share of look-acceptable-but-force-bad test frames rejected.
METRICS = ("train_accuracy", "val_accuracy", "val_balanced_accuracy", "val_roc_auc", "val_f1", "val_ece",
           "truth_accuracy", "truth_balanced_accuracy", "force_only_bad_rejected")
# Deng et al. 2021 (Sec. IV): the image-only VGG-16 classifier and the full model.
# Their split is not stated (validation above training suggests shared subjects).
PAPER = {IMAGE_ONLY: {"train_accuracy": 0.9689, "val_accuracy": 0.9561},
         "net4": {"train_accuracy": 0.8485, "val_accuracy": 0.8850}}


@dataclasses.dataclass
class AblationResult:
    out: str
    rows: list[dict]
    summary: dict  # model -> metric -> {"mean", "std", "n"}
    table: str  # Markdown
    chart: str | None
    stopped: bool = False


def _tagged(job, tag: str):
    """Re-yield a fit() job's events under ``tag``; its last event becomes ``run``."""
    while True:
        try:
            event = next(job)
        except StopIteration as end:
            return end.value
        event.stage = f"{tag} {event.stage}".strip()
        if event.kind in ("done", "stopped"):
            event.kind = "run"
        yield event


def _row(run, seed, split, model: str, result, chosen_on: str = "validation") -> dict:
    """One model of one fold: its test figures (or, for the leaky random split, its validation's)."""
    rep = result.test_report or result.report
    truth = rep.get("vs_truth", {})
    trap = rep.get("force_only_bad", {})
    best = result.best_metrics or {}
    row = {"run": run, "seed": seed, "val_subject": ",".join(split.test_subjects) or "random frames",
           "val_subjects": ",".join(split.val_subjects), "model": model, "best_epoch": int(result.best_epoch),
           "n_test": int(rep.get("n", 0)), "n_force_only_bad": int(trap.get("n", 0)), "chosen_on": chosen_on}
    values = {"train_accuracy": best.get("train_accuracy"), "val_accuracy": rep.get("accuracy"),
              "val_balanced_accuracy": rep.get("balanced_accuracy"), "val_roc_auc": rep.get("roc_auc"),
              "val_f1": rep.get("f1"), "val_ece": rep.get("ece"), "truth_accuracy": truth.get("accuracy"),
              "truth_balanced_accuracy": truth.get("balanced_accuracy"),
              "force_only_bad_rejected": trap.get("rejected")}
    row.update({m: math.nan if values[m] is None else float(values[m]) for m in METRICS})
    return row


def summarize(rows: list[dict]) -> dict:
    out: dict = {}
    for model in ALL_MODELS:
        mine = [r for r in rows if r["model"] == model and r.get("chosen_on") != "random"]
        if not mine:
            continue
        out[model] = {}
        for m in METRICS:
            values = np.array([r[m] for r in mine], dtype=np.float64)
            values = values[~np.isnan(values)]
            std = float(values.std(ddof=1)) if len(values) > 1 else 0.0
            out[model][m] = {"mean": float(values.mean()) if len(values) else math.nan, "std": std, "n": int(len(values))}
    return out


def _pm(cell: dict) -> str:
    return "n/a" if math.isnan(cell["mean"]) else f"{cell['mean']:.3f} ± {cell['std']:.3f}"


def markdown_table(summary: dict) -> str:
    lines = [
        "| model | inputs | train accuracy | test accuracy | test balanced acc. | test ROC-AUC | test F1 | test ECE "
        "| accuracy vs truth | balanced acc. vs truth | look-ok force-bad rejected | paper train | paper val |",
        "|---|---|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    for model, cells in summary.items():
        paper = PAPER.get(model, {})
        ptrain = f"{paper['train_accuracy']:.4f}" if paper else "-"
        pval = f"{paper['val_accuracy']:.4f}" if paper else "-"
        lines.append(f"| {MODEL_TITLES[model]} | {MODEL_INPUTS[model]} | " + " | ".join(_pm(cells[m]) for m in METRICS)
                     + f" | {ptrain} | {pval} |")
    return "\n".join(lines)


def chart(summary: dict, path: Path, title: str) -> Path:
    models = list(summary)
    series = {
        "train": ([summary[m]["train_accuracy"]["mean"] for m in models], [summary[m]["train_accuracy"]["std"] for m in models]),
        "test (held-out subjects)": ([summary[m]["val_accuracy"]["mean"] for m in models],
                                     [summary[m]["val_accuracy"]["std"] for m in models]),
    }
    refs = {
        "train": [PAPER.get(m, {}).get("train_accuracy") for m in models],
        "test (held-out subjects)": [PAPER.get(m, {}).get("val_accuracy") for m in models],
    }
    return bar_chart([MODEL_TITLES[m] for m in models], series, path, title=title, references=refs,
                     reference_label="paper (its own split)")


def _parse_variant(name: str) -> tuple[str, bool, str]:
    """(variant, with the force reference, objective) of a model's name: net4, net4+ref, net4-move."""
    objective = "paper"
    for o in MOVE_OBJECTIVES:
        if name.endswith("-" + o) and name[: -len(o) - 1] in VARIANTS:
            return name[: -len(o) - 1], False, o
    base = name[: -len(REFERENCE_SUFFIX)] if name.endswith(REFERENCE_SUFFIX) else name
    if base not in VARIANTS:
        raise ConfigError(f"unknown variant {name!r}: choose from {', '.join(ALL_MODELS[1:])}")
    return base, name.endswith(REFERENCE_SUFFIX), objective


def make_folds(subjects, scheme: str = "kfold", folds: int = 5, seed: int = 0) -> list:
    """The per-subject folds: train / validation (checkpoint choice) / test subjects."""
    n = len(set(np.asarray(subjects, dtype=object).tolist()))
    if scheme not in SCHEMES:
        raise ConfigError(f"unknown scheme {scheme!r}: choose one of {', '.join(SCHEMES)}")
    if n < 3:
        raise ConfigError(f"the ablation needs at least 3 subjects (train, validation, test); the data have {n}")
    if scheme == "kfold":
        return kfold_with_validation(subjects, min(int(folds), n), seed=seed)
    out = []
    names = sorted(set(np.asarray(subjects, dtype=object).tolist()))
    for i, held in enumerate(leave_one_subject_out(subjects)):
        test = held.val_subjects[0]
        rest = [x for x in names if x != test]
        out.append(subject_split(subjects, (rest[i % len(rest)],), (test,)))
    return out


def ablate(base: TrainConfig, runs: int | None = None, variants=VARIANTS, stop=None, prepared=None, opener=None,
           scheme: str = "kfold", folds: int = 5, random_split: bool = False, seeds: int = 1, resume: bool = False,
           part: tuple[int, int] | None = None):
    """A generator of Progress; returns (and attaches to ``done``) an :class:`AblationResult`.

    ``runs``: how many of the folds to run (default all); ``seeds``: training runs per
    fold (seed ``base.seed + 1000 * s``; the folds stay the same); ``variants`` may
    include "net2+ref" / "net4+ref" (the causal force reference as an extra input);
    ``resume``: go on with an ablation in ``base.out`` (finished models are read back);
    ``part=(k, n)``: train only every n-th (fold, seed) from the k-th, for n processes
    sharing one folder (each writes its models' folders only; a last run with
    ``resume=True`` reads them all back and writes the tables).
    """
    if not base.out:
        raise ConfigError("the ablation needs an output folder (--out DIR)")
    if runs is not None and runs < 1:
        raise ConfigError(f"runs must be >= 1, got {runs}")
    if int(seeds) < 1:
        raise ConfigError(f"seeds must be >= 1, got {seeds}")
    if base.epochs < 1:
        raise ConfigError("the ablation trains every model for epochs >= 1 (after the warm start, if any)")
    parsed = [(v, *_parse_variant(v)) for v in variants]
    base = base.replace(split="subject", resume=None, init_from=None, force_reference=False).validated()
    out = Path(base.out)
    if (out / "ablation.csv").exists() and not resume:
        raise ConfigError(f"{out} already holds an ablation (ablation.csv): choose another --out, or resume it")
    if resume and (out / "ablation.json").exists():
        # read as a checkpoint's config is: fields it predates take the values it was trained with
        saved = TrainConfig.from_dict(json.loads((out / "ablation.json").read_text()).get("config", {})).to_dict()
        changed = sorted(k for k in _SAME_TO_RESUME if saved[k] != base.to_dict()[k])
        if changed:
            raise ConfigError(f"{out} holds an ablation trained with other {', '.join(changed)}: "
                              "resume it with the same settings, or choose another --out")
    if prepared is None:
        prepared = yield from prepare_data(base, opener=opener)
    splits = make_folds(prepared.frames.subject, scheme, folds, base.seed)
    splits = splits[: runs or len(splits)]
    out.mkdir(parents=True, exist_ok=True)
    rows: list[dict] = []
    plan = [(r + 1, s, split, "validation") for r, split in enumerate(splits) for s in range(int(seeds))]
    if random_split:
        plan.append(("random", 0, None, "random"))
    if part is not None:
        k, n = part
        if not (0 <= k < n):
            raise ConfigError(f"part must be (k, n) with 0 <= k < n, got {part}")
        plan = plan[k::n]
    for run, seed_index, split, chosen_on in plan:
        seed = base.seed + 1000 * seed_index + (run if isinstance(run, int) else 0)
        run_dir = out / (f"run-{run:02d}" if isinstance(run, int) else "run-random")
        if seeds > 1:
            run_dir = run_dir / f"seed-{seed_index}"
        if split is None:  # the leaky random frame split: validation frames of the training subjects
            from usdemo.model.splits import random_frames

            split = random_frames(len(prepared.frames), base.val_fraction, seed)
            common = {"split": "random", "val_subject": None, "test_subjects": None, "seed": seed}
        else:
            common = {"split": "subject", "val_subject": ",".join(split.val_subjects),
                      "test_subjects": ",".join(split.test_subjects), "seed": seed}
        tag = f"run {run}/{len(splits)}" if isinstance(run, int) else "random split (leaky)"
        if seeds > 1:
            tag += f" seed {seed_index + 1}/{seeds}"
        init, models = None, [m for m in parsed if not (chosen_on == "random" and m[2])]
        if base.warm_epochs:
            cfg = base.replace(variant=IMAGE_ONLY, epochs=0, warm_start_epochs=base.warm_epochs,
                               out=str(run_dir / "warm-start"), **common)
            warm = yield from _model(cfg, stop, prepared, f"{tag} warm start", run, seed_index, seed, split,
                                     IMAGE_ONLY, chosen_on)
            if warm is None:
                return (yield from _stopped(out, rows))
            init, models = warm[1], [(IMAGE_ONLY, IMAGE_ONLY, False, "paper")] + models
        for name, variant, reference, objective in models:  # without a warm start each trains from scratch
            cfg = base.replace(variant=variant, warm_start_epochs=0, init_from=init, force_reference=reference,
                               objective=objective, out=str(run_dir / name), **common)
            done = yield from _model(cfg, stop, prepared, f"{tag} {name}", run, seed_index, seed, split, name, chosen_on)
            if done is None:
                return (yield from _stopped(out, rows))
            rows.append(done[0])
            if part is None:
                _write(out, rows, base, len(splits), scheme, seeds=int(seeds))
    if part is not None:
        result = AblationResult(str(out), rows, summarize(rows), markdown_table(summarize(rows)), None)
        yield Progress("done", message=f"ablation part {part[0] + 1} of {part[1]} finished", result=result)
        return result
    result = _write(out, rows, base, len(splits), scheme, with_chart=True, seeds=int(seeds))
    yield Progress("done", message="ablation finished", result=result)
    return result


# Settings an ablation cannot change halfway (resume refuses them).
_SAME_TO_RESUME = ("backbone", "image_size", "epochs", "warm_start_epochs", "batch_size", "lr", "momentum",
                   "weight_decay", "dropout", "labels", "seed", "augment", "pretrained", "branch_lr_scale", "branch_init",
                   "stay_fraction", "rank_weight", "select", "class_weight", "patience")


def _model(cfg: TrainConfig, stop, prepared, tag: str, run, seed_index: int, seed: int, split, name: str,
           chosen_on: str):
    """Train one model of the ablation, or read it back when an earlier run finished it.

    Returns (row, best checkpoint) or None when stopped. Its folder keeps ``row.json``
    and ``test_scores.npz`` (the test frames' rows and p_good)."""
    folder = Path(cfg.out)
    row_path, scores_path = folder / "row.json", folder / "test_scores.npz"
    if row_path.exists() and (folder / "best.pt").exists():
        yield Progress("run", stage=tag, message=f"{tag}: finished earlier, read back")
        row = json.loads(row_path.read_text())
        row.update({m: math.nan for m in (*METRICS, "sensitivity", "sensitivity_spread")
                    if m in row and row[m] is None})  # JSON keeps NaN as null
        return row, str(folder / "best.pt")
    if folder.exists():  # a model stopped halfway: begin it again
        import shutil

        shutil.rmtree(folder)
    t0 = time.perf_counter()
    result = yield from _tagged(fit(cfg, stop, prepared), tag)
    if result.stopped:
        return None
    row = _row(run, seed, split, name, result, chosen_on)
    sens = result.sensitivity or {}
    row.update(seed_index=int(seed_index), seconds=round(time.perf_counter() - t0, 1),
               sensitivity=sens.get("sensitivity", math.nan), sensitivity_spread=sens.get("spread", math.nan))
    if result.test_scores is not None:
        rows_, p_good = result.test_scores
        np.savez(scores_path, rows=np.asarray(rows_, dtype=np.int64), p_good=np.asarray(p_good, dtype=np.float64))
    row_path.write_text(json.dumps(jsonable(row)))
    return row, result.best


def _stopped(out: Path, rows: list[dict]):
    summary = summarize(rows)
    result = AblationResult(str(out), rows, summary, markdown_table(summary), None, stopped=True)
    yield Progress("stopped", message="ablation stopped; finished runs are in ablation.csv", result=result)
    return result


ROW_FIELDS = ["run", "seed", "val_subject", "val_subjects", "model", "best_epoch", "n_test", "n_force_only_bad",
              "chosen_on", *METRICS, "seed_index", "seconds", "sensitivity", "sensitivity_spread"]


def _write(out: Path, rows: list[dict], base: TrainConfig, runs: int, scheme: str = "kfold",
           with_chart: bool = False, seeds: int = 1) -> AblationResult:
    """Rewrite the outputs after every model, so an interrupted ablation keeps what it did."""
    with (out / "ablation.csv").open("w", newline="") as fh:
        writer = csv.DictWriter(fh, fieldnames=ROW_FIELDS, extrasaction="ignore")
        writer.writeheader()
        writer.writerows(rows)
    summary = summarize(rows)
    table = markdown_table(summary)
    (out / "ablation.md").write_text(table + "\n")
    (out / "ablation.json").write_text(json.dumps(jsonable(
        {"runs": runs, "seeds": seeds, "split": {"kfold": "grouped k-fold by subject", "loso": "leave-one-subject-out"}[scheme],
         "leaky": False, "leaky_rows": "chosen_on == 'random'", "config": base.to_dict(),
         "rows": rows, "summary": summary}), indent=2))
    png = None
    if with_chart and summary:
        size = base.input_size
        title = f"Ablation on {base.backbone} {size}x{size}: mean +- std over {runs} fold(s) x {seeds} seed(s)"
        png = str(chart(summary, out / "ablation.png", title))
    return AblationResult(str(out), rows, summary, table, png)
