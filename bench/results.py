"""Regenerate the results: the paper's ablation on a simulated 24-subject study, by subject.

    PYTHONPATH=. .venv/bin/python bench/results.py [--subjects 24] [--seconds 40] [--folds 5]
        [--epochs 3] [--warm-start-epochs 3] [--threads 1] [--json docs/results.json]

Simulates the study with the same job as ``usdemo simulate-study`` (cached in --cache,
keyed on the phantom version and every simulation argument, so a changed phantom never
reuses old recordings), runs the ablation (grouped 5-fold by subject; checkpoints chosen
on a validation part of the training subjects; each test fold scored once; a random
frame split beside, flagged leaky) with the CPU preset, and writes docs/results.json:
the git commit, the phantom version, the exact commands, torch version and per-fold
rows. docs/results.md and docs/img/ablation.png are then generated from that file alone
by bench/results_doc.py.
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

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))  # this checkout's usdemo, whatever is installed

from usdemo import __version__  # noqa: E402
from usdemo.jobs import run_to_end  # noqa: E402
from usdemo.model import TrainConfig, ablate, collect_frames  # noqa: E402
from usdemo.model.metrics import jsonable  # noqa: E402
from usdemo.sim.study import simulate_study  # noqa: E402
from usdemo.sim.version import phantom_version  # noqa: E402


def git_commit() -> dict:
    def git(*args):
        return subprocess.run(["git", *args], cwd=ROOT, capture_output=True, text=True).stdout.strip()

    dirty = git("status", "--porcelain", "--", "usdemo", "bench")
    return {"commit": git("rev-parse", "HEAD"), "dirty": bool(dirty)}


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


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--subjects", type=int, default=24)
    ap.add_argument("--seconds", type=float, default=40.0, help="seconds per simulated subject")
    ap.add_argument("--video-fps", type=float, default=10.0, help="frame rate of the simulated scans")
    ap.add_argument("--size", type=int, nargs=2, default=(128, 128), metavar=("W", "H"), help="simulated frame size")
    ap.add_argument("--annotators", type=int, default=3)
    ap.add_argument("--seed", type=int, default=0, help="population and training seed")
    ap.add_argument("--folds", type=int, default=5)
    ap.add_argument("--lr", type=float, default=1e-3, help="SGD learning rate (the paper's 1e-3; the batch-norm CPU preset trains faster at 1e-2)")
    ap.add_argument("--image-size", type=int, default=64, help="model input size (CPU preset: 64; 32 on a loaded machine)")
    ap.add_argument("--epochs", type=int, default=3)
    ap.add_argument("--warm-start-epochs", type=int, default=3)
    ap.add_argument("--variants", nargs="+", default=["net2", "net4", "net4+ref"])
    ap.add_argument("--no-random-split", action="store_true", help="skip the leaky random-frame run")
    ap.add_argument("--threads", type=int, default=1, help="torch CPU threads")
    ap.add_argument("--cache", type=Path, default=Path(tempfile.gettempdir()) / "usdemo-results")
    ap.add_argument("--out", type=Path, default=None, help="ablation run folder (default: CACHE/ablation-<time>)")
    ap.add_argument("--json", type=Path, default=ROOT / "docs" / "results.json")
    ap.add_argument("--no-doc", action="store_true", help="write the JSON only (no docs/results.md, no chart)")
    args = ap.parse_args()
    torch.set_num_threads(args.threads)
    start = time.perf_counter()
    sim_args = {"subjects": args.subjects, "seconds": args.seconds, "annotators": args.annotators, "seed": args.seed,
                "size": tuple(args.size), "video_fps": args.video_fps}
    folder = study_folder(args.cache, sim_args)
    sim_s = simulate(folder, sim_args)
    out = args.out or args.cache / f"ablation-{time.strftime('%Y%m%d-%H%M%S')}"
    cfg = TrainConfig(data=[str(folder)], out=str(out), backbone="small", image_size=args.image_size, epochs=args.epochs,
                      warm_start_epochs=args.warm_start_epochs, batch_size=20, lr=args.lr, labels="merged",
                      tensorboard=False, keep_epochs=1, threads=args.threads, seed=args.seed, device="cpu")
    result = None
    for event in ablate(cfg, variants=tuple(args.variants), folds=args.folds, random_split=not args.no_random_split):
        if event.kind == "run":
            rep = event.result.test_report or event.result.report
            print(f"{time.perf_counter() - start:7.0f} s  {event.stage}: test balanced accuracy "
                  f"{rep.get('balanced_accuracy', float('nan')):.3f}", flush=True)
        elif event.kind in ("done", "stopped"):
            result = event.result
    if result is None or result.stopped:
        print("the ablation did not finish; nothing written", file=sys.stderr)
        return 1
    size = " ".join(str(v) for v in args.size)
    doc = {
        "generator": "bench/results.py",
        **git_commit(),
        "phantom_version": phantom_version(),
        "usdemo_version": __version__,
        "torch_version": torch.__version__,
        "python_version": platform.python_version(),
        "machine": platform.machine(),
        "threads": torch.get_num_threads(),
        "commands": {
            "results": "PYTHONPATH=. .venv/bin/python bench/results.py " + " ".join(sys.argv[1:]),
            "study": (f"usdemo simulate-study DIR --subjects {args.subjects} --seconds {args.seconds:g} "
                      f"--annotators {args.annotators} --seed {args.seed} --size {args.size[0]}x{args.size[1]} "
                      f"--video-fps {args.video_fps:g}"),
            "doc": "PYTHONPATH=. .venv/bin/python bench/results_doc.py " + str(args.json.relative_to(ROOT) if args.json.is_relative_to(ROOT) else args.json),
        },
        "simulation": {**sim_args, "size": size, "seconds_taken": sim_s},
        "training": {"backbone": cfg.backbone, "image_size": cfg.image_size, "epochs": cfg.epochs,
                     "warm_start_epochs": cfg.warm_start_epochs, "batch_size": cfg.batch_size, "lr": cfg.lr,
                     "momentum": cfg.momentum, "labels": cfg.labels, "folds": args.folds, "scheme": "kfold",
                     "variants": list(args.variants), "random_split": not args.no_random_split,
                     "val_share_of_training_subjects": 0.2, "checkpoint": "best validation balanced accuracy"},
        "subjects": study_facts(folder),
        "rows": result.rows,
        "elapsed_s": time.perf_counter() - start,
    }
    args.json.parent.mkdir(parents=True, exist_ok=True)
    args.json.write_text(json.dumps(jsonable(doc), indent=2) + "\n")
    print(result.table)
    print(f"wrote {args.json} ({doc['elapsed_s'] / 60:.1f} min)")
    if not args.no_doc:
        from results_doc import render

        md, png = render(args.json)
        print(f"wrote {md} and {png}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
