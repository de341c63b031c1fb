"""Regenerate the results: the paper's ablation on a simulated 24-subject study, paired by subject.

    PYTHONPATH=. .venv/bin/python bench/results.py [--subjects 24] [--seconds 30] [--folds 6]
        [--seeds 3] [--epochs 8] [--warm-start-epochs 3] [--select ranking] [--jobs 2] [--json docs/results.json]
    PYTHONPATH=. .venv/bin/python bench/results.py --quick      # a CI-sized smoke run, same code

Simulates the study with the same job as ``usdemo simulate-study`` (cached in --cache,
keyed on the phantom version and every simulation argument, so a changed phantom never
reuses old recordings), runs the ablation (image-only, Net1-Net4; grouped k-fold by
subject, --seeds training runs per fold, one warm start per fold and seed serving every
model, equal epochs after it; checkpoints chosen on a validation part of the training
subjects; each test fold scored once) with the CPU preset, then the statistics paired by
held-out subject (usdemo.model.ablation_stats) and the phantom's ceiling
(usdemo.model.ceiling), and writes docs/results.json: the git commit, the phantom
version, the exact commands, the time each part took, per-model rows and per-subject
figures. Every trained model stays in its folder under --cache (keyed on the inputs), so
a stopped run goes on where it stopped. docs/results.md and its charts are then generated
from that file alone by bench/results_doc.py.
"""

from __future__ import annotations

import argparse
import hashlib
import json
import platform
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
import torch

from _common import ROOT, git_commit  # noqa: E402  (this checkout's usdemo first on sys.path)

from usdemo import __version__  # noqa: E402
from usdemo.jobs import run_to_end  # noqa: E402
from usdemo.model import TrainConfig, ablate, collect_frames  # noqa: E402
from usdemo.model.metrics import jsonable  # noqa: E402
from usdemo.sim.study import simulate_study  # noqa: E402
from usdemo.sim.version import phantom_version  # noqa: E402


def study_folder(cache: Path, sim_args: dict) -> Path:
    key = hashlib.sha256(json.dumps({"phantom": phantom_version(), **sim_args}, sort_keys=True).encode()).hexdigest()[:12]
    return cache / f"study-{phantom_version()}-{key}"


def simulate(folder: Path, sim_args: dict) -> float:
    """The cached study, or a fresh one (a half-made one is discarded). Returns seconds spent."""
    done = folder / "COMPLETE"
    if done.exists():
        print(f"reusing {folder} (phantom {phantom_version()})", flush=True)
        return 0.0
    if folder.exists():
        import shutil

        shutil.rmtree(folder)
    start = time.perf_counter()
    last = [0.0]

    def show(event):
        if time.perf_counter() - last[0] > 10 or event.final:
            last[0] = time.perf_counter()
            print(f"{time.perf_counter() - start:7.0f} s  {event.stage or event.message}", flush=True)

    run_to_end(simulate_study(folder, **sim_args), show)
    done.write_text(phantom_version() + "\n")
    return time.perf_counter() - start


def study_facts(folder: Path) -> dict:
    """Per subject: frames, good share by the truth and by the merged votes, look-ok force-bad share."""
    truth = collect_frames([str(folder)], labels="sim")
    merged = collect_frames([str(folder)], labels="merged")
    out = {}
    for i, s in enumerate(truth.sources):
        rows = truth.source == i
        mrows = merged.source == [j for j, m in enumerate(merged.sources) if m.session_id == s.session_id][0]
        out[s.subject] = {"frames": int(rows.sum()), "good_truth": float(truth.label[rows].mean()),
                          "good_merged": float(merged.label[mrows].mean()),
                          "merged_agrees_with_truth": float(np.mean(merged.label[mrows] == merged.truth[mrows])),
                          "force_only_bad": float(truth.force_only_bad[rows].mean()),
                          "reference_force_n": s.reference_n}
    return out


CODE = ("usdemo", "bench")  # what "dirty" is judged on: the code, not the docs this run rewrites
QUICK = {"subjects": 4, "seconds": 6.0, "video_fps": 4.0, "size": (48, 48), "folds": 2, "seeds": 2, "epochs": 1,
         "warm_start_epochs": 1, "variants": ["net4"], "image_size": 32, "bootstrap": 100}


def parse(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--subjects", type=int, default=24)
    ap.add_argument("--seconds", type=float, default=30.0, help="seconds per simulated subject")
    ap.add_argument("--video-fps", type=float, default=6.0, help="frame rate of the simulated scans")
    ap.add_argument("--size", type=int, nargs=2, default=(128, 128), metavar=("W", "H"), help="simulated frame size")
    ap.add_argument("--annotators", type=int, default=3)
    ap.add_argument("--seed", type=int, default=0, help="population and training seed")
    ap.add_argument("--folds", type=int, default=6, help="grouped k-fold by subject (every subject held out once)")
    ap.add_argument("--seeds", type=int, default=3, help="training runs per fold")
    ap.add_argument("--lr", type=float, default=1e-2, help="SGD learning rate (the batch-norm CPU preset trains at 1e-2)")
    ap.add_argument("--image-size", type=int, default=32, help="model input size")
    ap.add_argument("--backbone", default="small", help="image encoder preset (small, medium: the CPU presets)")
    ap.add_argument("--select", default="ranking", choices=("balanced_accuracy", "ranking"),
                    help="what chooses each model's checkpoint on validation (TrainConfig.select)")
    ap.add_argument("--patience", type=int, default=None, help="early stopping after N epochs without a better validation")
    ap.add_argument("--epochs", type=int, default=8, help="epochs every model trains after the warm start")
    ap.add_argument("--warm-start-epochs", type=int, default=3)
    ap.add_argument("--variants", nargs="+", default=["net1", "net2", "net3", "net4"])
    ap.add_argument("--branch-lr-scale", type=float, default=TrainConfig.branch_lr_scale,
                    help="learning rate of the pose/force branch and head, times --lr (1 with --branch-init 0: the "
                         "scheme before the branch had its own rate)")
    ap.add_argument("--branch-init", type=float, default=TrainConfig.branch_init,
                    help="the joint head's pose/force columns at the start, times their own init (0: zero)")
    ap.add_argument("--bootstrap", type=int, default=2000, help="subject resamples for the force-use intervals")
    ap.add_argument("--random-split", action="store_true", help="add the leaky random-frame run beside")
    ap.add_argument("--threads", type=int, default=1, help="torch CPU threads per process")
    ap.add_argument("--jobs", type=int, default=1, help="training processes in parallel (each one fold and seed at a time)")
    ap.add_argument("--part", default=None, help=argparse.SUPPRESS)  # K/N: one of --jobs' processes
    ap.add_argument("--quick", action="store_true", help="a CI-sized run of the same code: " + ", ".join(
        f"{k} {v}" for k, v in QUICK.items()))
    ap.add_argument("--cache", type=Path, default=Path(tempfile.gettempdir()) / "usdemo-results")
    ap.add_argument("--out", type=Path, default=None, help="ablation folder (default: CACHE/ablation-<key of the inputs>)")
    ap.add_argument("--json", type=Path, default=ROOT / "docs" / "results.json")
    ap.add_argument("--no-doc", action="store_true", help="write the JSON only (no docs/results.md, no chart)")
    args = ap.parse_args(argv)
    if args.quick:
        for k, v in QUICK.items():
            setattr(args, k, v)
    return args


def simulation_arguments(args) -> dict:
    return {"subjects": args.subjects, "seconds": args.seconds, "annotators": args.annotators, "seed": args.seed,
            "size": tuple(args.size), "video_fps": args.video_fps}


def train_config(args, folder: Path, out: Path) -> TrainConfig:
    return TrainConfig(data=[str(folder)], out=str(out), backbone=args.backbone, image_size=args.image_size, epochs=args.epochs,
                       warm_start_epochs=args.warm_start_epochs, batch_size=20, lr=args.lr, labels="merged",
                       tensorboard=False, keep_epochs=1, threads=args.threads, seed=args.seed, device="cpu",
                       branch_lr_scale=args.branch_lr_scale, branch_init=args.branch_init, select=args.select,
                       patience=args.patience)


def ablation_folder(args, sim_args: dict) -> Path:
    if args.out is not None:
        return args.out
    key = {"sim": sim_args, "phantom": phantom_version(), "folds": args.folds, "seeds": args.seeds, "lr": args.lr,
           "image_size": args.image_size, "epochs": args.epochs, "warm": args.warm_start_epochs,
           "variants": sorted(args.variants), "random": args.random_split}
    if args.backbone != "small":  # the small preset keeps the key it had before the choice existed
        key["backbone"] = args.backbone
    if args.select != "balanced_accuracy" or args.patience:  # as must the other choices' defaults
        key["select"] = [args.select, args.patience]
    if (args.branch_lr_scale, args.branch_init) != (1.0, 0.0):
        # the scheme before the branch had its own rate keeps the key it had then, so its folders are found
        key["branch"] = [args.branch_lr_scale, args.branch_init]
    digest = hashlib.sha256(json.dumps(key, sort_keys=True, default=str).encode()).hexdigest()[:12]
    return args.cache / f"ablation-{digest}"


def stamp_trained(out: Path, stage: str, commit: str) -> None:
    """Write the commit that trained a model into its row.json (the stage names its folder)."""
    import re

    m = re.match(r"run (\d+)/\d+(?: seed (\d+)/\d+)? (.+)$", stage)
    if not m:
        return
    run, seed, name = int(m.group(1)), m.group(2), m.group(3).strip()
    folder = out / f"run-{run:02d}" / (f"seed-{int(seed) - 1}" if seed else "") / ("warm-start" if name == "warm start" else name)
    row_path = folder / "row.json"
    if row_path.exists():
        row = json.loads(row_path.read_text())
        row.setdefault("trained_by", commit)
        row_path.write_text(json.dumps(row))


def trained_by(out: Path) -> list[str]:
    """The commits that trained this folder's models, from their row.json ('unrecorded' before it was kept)."""
    found = {}
    for row_path in sorted(out.glob("run-*/**/row.json")):
        c = json.loads(row_path.read_text()).get("trained_by", "unrecorded")
        found[c] = found.get(c, 0) + 1
    return [f"{c} ({n} models)" for c, n in found.items()]


def run_ablation(args, cfg: TrainConfig, start: float, part=None):
    result = None
    g = git_commit(CODE)
    commit = g["commit"] + ("-dirty" if g["dirty"] else "")
    job = ablate(cfg, variants=tuple(args.variants), folds=args.folds, random_split=args.random_split, seeds=args.seeds,
                 resume=True, part=part)
    for event in job:
        if event.kind == "run":
            if event.result is None:
                continue
            stamp_trained(Path(cfg.out), event.stage, commit)
            rep = event.result.test_report or event.result.report
            print(f"{time.perf_counter() - start:7.0f} s  {event.stage}: test balanced accuracy "
                  f"{rep.get('balanced_accuracy', float('nan')):.3f}", flush=True)
        elif event.kind in ("done", "stopped"):
            result = event.result
    return result


def parallel_parts(args, n: int) -> None:
    """--jobs N: N processes of this script, each on every N-th (fold, seed), into one folder."""
    argv = [a for a in sys.argv[1:]]
    procs = []
    for k in range(n):
        cmd = [sys.executable, str(Path(__file__).resolve()), *argv, "--part", f"{k}/{n}", "--no-doc"]
        procs.append(subprocess.Popen(cmd))
    codes = [p.wait() for p in procs]
    if any(codes):
        raise SystemExit(f"a training process failed (exit codes {codes}); rerun: finished models are kept")


def statistics(held, frames, variants, boot: int) -> dict:
    from usdemo.model.ablation_stats import comparisons, force_use, per_subject, run_to_run

    table = per_subject(held, frames)
    models = [m for m in ["image", *variants] if m in table]
    pairs = [(v, "image") for v in variants] + [("net4", v) for v in ("net1", "net2", "net3") if v in variants]
    # a variant trained with another objective (net4-move) against the same variant with the paper's
    pairs += [(v, v.split("-", 1)[0]) for v in variants if "-" in v and v.split("-", 1)[0] in variants]
    return {"per_subject": table,
            "comparisons": {metric: comparisons(table, pairs, metric)
                            for metric in ("balanced_accuracy", "truth_balanced_accuracy")},
            "run_to_run": {m: {metric: run_to_run(table, m, metric)
                               for metric in ("balanced_accuracy", "truth_balanced_accuracy")} for m in models},
            "force_use": force_use(held, frames, boot=boot)}


def ceiling_figures(frames, splits, seed: int, boot: int) -> dict:
    from usdemo.model.ablation_stats import comparisons, force_use, per_subject
    from usdemo.model.ceiling import ceiling

    held = ceiling(frames, splits, seed)
    table = per_subject(held, frames)
    pairs = [("image truth + wrench", "image truth, learned"), ("image truth, learned", "image truth")]
    return {"per_subject": table, "comparisons": {m: comparisons(table, pairs, m)
                                                  for m in ("balanced_accuracy", "truth_balanced_accuracy")},
            "force_use": force_use(held, frames, baseline="image truth, learned", boot=boot)}


def record_commit(out: Path, commit: dict) -> list[str]:
    """The commits whose code trained this folder's models (one line per run of this script)."""
    path = out / "COMMITS"
    seen = path.read_text().split() if path.exists() else []
    if commit["commit"] + ("-dirty" if commit["dirty"] else "") not in seen:
        seen.append(commit["commit"] + ("-dirty" if commit["dirty"] else ""))
        path.write_text("\n".join(seen) + "\n")
    return seen


def main(argv=None) -> int:
    args = parse(argv)
    torch.set_num_threads(args.threads)
    start = time.perf_counter()
    timings = {}
    sim_args = simulation_arguments(args)
    folder = study_folder(args.cache, sim_args)
    if args.part is None:
        timings["simulate_s"] = round(simulate(folder, sim_args), 1)
    out = ablation_folder(args, sim_args)
    cfg = train_config(args, folder, out)
    if args.part is not None:
        k, n = (int(v) for v in args.part.split("/"))
        result = run_ablation(args, cfg, start, part=(k, n))
        return 0 if result is not None and not result.stopped else 1
    out.mkdir(parents=True, exist_ok=True)
    commits = record_commit(out, git_commit(CODE))
    t0 = time.perf_counter()
    if args.jobs > 1:
        parallel_parts(args, args.jobs)
    result = run_ablation(args, cfg, start)
    timings["ablation_s"] = round(time.perf_counter() - t0, 1)
    if result is None or result.stopped:
        print("the ablation did not finish; what finished is kept in " + str(out), file=sys.stderr)
        return 1
    t0 = time.perf_counter()
    from usdemo.model.ablation import make_folds
    from usdemo.model.ablation_stats import read_held_out

    frames = collect_frames([str(folder)], labels="merged")
    held = read_held_out(out)
    figures = statistics(held, frames, list(args.variants), args.bootstrap)
    splits = make_folds(frames.subject, "kfold", args.folds, args.seed)
    ceiling = ceiling_figures(frames, splits, args.seed, args.bootstrap)
    timings["statistics_s"] = round(time.perf_counter() - t0, 1)
    trained_s = sum(r.get("seconds") or 0.0 for r in result.rows)
    size = " ".join(str(v) for v in args.size)
    command = "PYTHONPATH=. .venv/bin/python bench/results.py " + " ".join(sys.argv[1:] if argv is None else argv)
    doc = {
        "generator": "bench/results.py",
        **git_commit(CODE),
        "opened_by_commits": commits,  # every run of this script on the folder, training or reading back
        "trained_by_commits": trained_by(out),
        "phantom_version": phantom_version(),
        "usdemo_version": __version__,
        "torch_version": torch.__version__,
        "python_version": platform.python_version(),
        "machine": platform.machine(),
        "threads": torch.get_num_threads(),
        "jobs": args.jobs,
        "quick": bool(args.quick),
        "commands": {
            "results": command,
            "study": (f"usdemo simulate-study DIR --subjects {args.subjects} --seconds {args.seconds:g} "
                      f"--annotators {args.annotators} --seed {args.seed} --size {args.size[0]}x{args.size[1]} "
                      f"--video-fps {args.video_fps:g}"),
            "doc": "PYTHONPATH=. .venv/bin/python bench/results_doc.py " + str(args.json.relative_to(ROOT) if args.json.is_relative_to(ROOT) else args.json),
        },
        "simulation": {**sim_args, "size": size, "seconds_taken": timings.get("simulate_s", 0.0)},
        "training": {"backbone": cfg.backbone, "image_size": cfg.image_size, "epochs": cfg.epochs,
                     "warm_start_epochs": cfg.warm_start_epochs, "batch_size": cfg.batch_size, "lr": cfg.lr,
                     "momentum": cfg.momentum, "labels": cfg.labels, "folds": args.folds, "seeds": args.seeds,
                     "scheme": "kfold", "variants": ["image", *args.variants], "random_split": args.random_split,
                     "val_share_of_training_subjects": 0.2,
                     "checkpoint": ("best validation move ranking (then balanced accuracy)" if args.select == "ranking"
                                    else "best validation balanced accuracy") + ", the warm start (epoch 0) among the candidates",
                     "branch_lr_scale": args.branch_lr_scale, "branch_init": args.branch_init,
                     "select": args.select, "patience": args.patience,
                     "model_seconds_sum": round(trained_s, 1)},
        "subjects": study_facts(folder),
        "rows": result.rows,
        **figures,
        "ceiling": ceiling,
        "timings": timings,
        "elapsed_s": time.perf_counter() - start,
    }
    args.json.parent.mkdir(parents=True, exist_ok=True)
    args.json.write_text(json.dumps(jsonable(doc), indent=2) + "\n")
    print(result.table)
    print("time: " + ", ".join(f"{k[:-2]} {v / 60:.1f} min" for k, v in timings.items())
          + f"; the models' own training times add up to {trained_s / 60:.1f} min")
    print(f"wrote {args.json} ({doc['elapsed_s'] / 60:.1f} min)")
    if not args.no_doc:
        from results_doc import render

        md, png = render(args.json)
        print(f"wrote {md} and {png}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
