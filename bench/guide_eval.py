"""Closed-loop guidance on the phantom: train small Net1/Net2/Net4, run guide-eval on unseen subjects.

    nice -n 10 .venv/bin/python bench/guide_eval.py [--work DIR] [--json docs/guidance.json]
        [--train-subjects 1 2 3 4] [--eval-subjects 5 6] [--seconds 60] [--fps 15]
        [--warm-epochs 3] [--epochs 3] [--starts 60] [--steps 10]
        [--samplers paper cem:200 gmm:200] [--variants net1 net2 net4] [--threads 1]
    .venv/bin/python bench/guide_eval.py --merge part1.json part2.json ... --json docs/guidance.json

1. simulates one recording per training subject (320x240, --fps) into --work/data;
2. trains the image-only warm start once (small backbone, 64x64, split 'none': every
   checkpoint is chosen on training data), then Net1, Net2 and Net4 from it; training
   writes each run's feasible sets from the training subjects;
3. runs the closed-loop evaluation (usdemo.guide.closed_loop) of every model on the
   evaluation subjects, which no model saw, with every sampler of --samplers;
4. writes the JSON (--json): the git commit, every input, training times and the
   guide-eval result of each model. ``bench/guidance_report.py`` turns it into
   docs/guidance.md and the guidance section of docs/performance.md.
"""

from __future__ import annotations

import argparse
import json
import platform
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import torch

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))  # this checkout, whatever the venv was installed from

from usdemo import __version__  # noqa: E402
from usdemo.guide.closed_loop import EvalConfig, guide_eval  # noqa: E402
from usdemo.guide.geometry import Bound  # noqa: E402
from usdemo.jobs import run_to_end  # noqa: E402
from usdemo.model import TrainConfig, fit  # noqa: E402


def git_commit() -> dict:
    def run(*args):
        return subprocess.run(["git", *args], cwd=ROOT, capture_output=True, text=True).stdout.strip()

    return {"commit": run("rev-parse", "HEAD"), "dirty": bool(run("status", "--porcelain", "--untracked-files=no"))}


def simulate(folder: Path, subjects, seconds: float, fps: float) -> list[str]:
    from usdemo.sim.record import SimulateConfig, simulate_recording

    folder.mkdir(parents=True, exist_ok=True)
    paths = []
    for k in subjects:
        path = folder / f"subject-{k}-{seconds:g}s-{fps:g}fps.h5"
        if not path.exists():
            print(f"simulating {path.name}", flush=True)
            run_to_end(_frames(simulate_recording(path, SimulateConfig(subject=k, seconds=seconds, seed=k,
                                                                       video_fps=fps, size=(320, 240)))))
        paths.append(str(path))
    return paths


def _frames(gen):
    for _ in gen:
        yield None


def train(data, out: Path, variant: str, epochs: int, threads: int, init_from: str | None = None, seed: int = 0):
    cfg = TrainConfig(data=data, out=str(out), variant=variant, backbone="small", epochs=epochs if variant != "image" else 0,
                      warm_start_epochs=epochs if variant == "image" else None, init_from=init_from, split="none",
                      threads=threads, tensorboard=False, seed=seed)
    info_path = out / "bench-training.json"
    if (out / "best.pt").exists() and info_path.exists():  # trained by an earlier run with the same inputs
        return str(out / "best.pt"), {**json.loads(info_path.read_text()), "reused": True}
    t0 = time.perf_counter()
    result = run_to_end(fit(cfg))
    seconds = time.perf_counter() - t0
    print(f"trained {variant} in {seconds:.0f} s: {result.best_metrics.get('train_accuracy', float('nan')):.3f} train accuracy", flush=True)
    info = {"seconds": round(seconds, 1), "train_accuracy": result.best_metrics.get("train_accuracy"),
            "train_loss": result.best_metrics.get("train_loss"), "epochs": epochs, "commit": git_commit()["commit"]}
    info_path.write_text(json.dumps(info))
    return result.best, info


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--work", type=Path, default=Path(tempfile.gettempdir()) / "usdemo-guide-eval")
    ap.add_argument("--json", type=Path, default=ROOT / "docs" / "guidance.json")
    ap.add_argument("--train-subjects", type=int, nargs="+", default=[1, 2, 3, 4])
    ap.add_argument("--eval-subjects", type=int, nargs="+", default=[5, 6])
    ap.add_argument("--seconds", type=float, default=60.0)
    ap.add_argument("--fps", type=float, default=15.0)
    ap.add_argument("--warm-epochs", type=int, default=3)
    ap.add_argument("--epochs", type=int, default=3)
    ap.add_argument("--starts", type=int, default=60)
    ap.add_argument("--steps", type=int, default=10)
    ap.add_argument("--samplers", nargs="+", default=["paper", "cem:200", "gmm:200"])
    ap.add_argument("--variants", nargs="+", default=["net1", "net2", "net4"])
    ap.add_argument("--bound-deg", type=float, default=10.0)
    ap.add_argument("--bound-force", type=float, default=3.0)
    ap.add_argument("--threads", type=int, default=1)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--merge", type=Path, nargs="+", metavar="PART.json",
                    help="instead of running: merge the results of runs of this script that split --variants between them "
                         "(same commit, same other inputs) into --json")
    args = ap.parse_args(argv)
    if args.merge:
        return merge(args.merge, args.json)
    torch.set_num_threads(args.threads)
    commit = git_commit()  # the code that runs: taken before anything else
    t_start = time.perf_counter()
    data = simulate(args.work / "data", args.train_subjects, args.seconds, args.fps)
    runs = args.work / f"runs-{args.warm_epochs}-{args.epochs}-{args.seed}"
    warm, warm_info = train(data, runs / "image", "image", args.warm_epochs, args.threads, seed=args.seed)
    training = {"image": warm_info}
    evals = {}
    for variant in args.variants:
        best, info = train(data, runs / variant, variant, args.epochs, args.threads, init_from=warm, seed=args.seed)
        training[variant] = info
        cfg = EvalConfig(checkpoint=best, subjects=tuple(args.eval_subjects), starts=args.starts, steps=args.steps,
                         samplers=tuple(args.samplers), bound=Bound(args.bound_deg, args.bound_force), seed=args.seed)
        t0 = time.perf_counter()
        evals[variant] = run_to_end(guide_eval(cfg))
        main_method = evals[variant]["methods"][0]
        print(f"{variant}: {main_method['method']} success {main_method['success_rate']} "
              f"({time.perf_counter() - t0:.0f} s)", flush=True)
        _write(args, argv, commit, training, evals, t_start)  # after every model: a stopped run keeps what it did
    _write(args, argv, commit, training, evals, t_start)
    print(f"wrote {args.json}")
    return 0


def merge(parts: list[Path], out_path: Path) -> int:
    """One result file from runs that each evaluated some of the models, in parallel."""
    docs = [json.loads(p.read_text()) for p in parts]
    first = docs[0]
    for d in docs[1:]:
        same = {k: v for k, v in d["inputs"].items() if k not in ("variants", "merge")}
        if d["commit"] != first["commit"] or same != {k: v for k, v in first["inputs"].items() if k not in ("variants", "merge")}:
            raise SystemExit(f"cannot merge: {parts[0]} and another part differ in commit or inputs")
    out = {**first, "command": " ; ".join(d["command"] for d in docs), "dirty": any(d["dirty"] for d in docs),
           "inputs": {**first["inputs"], "variants": [v for d in docs for v in d["inputs"]["variants"]]},
           "training": {k: v for d in docs for k, v in d["training"].items()},
           "evals": {k: v for d in docs for k, v in d["evals"].items()},
           "seconds": max(d["seconds"] for d in docs), "parallel_parts": len(docs)}
    out["inputs"].pop("merge", None)
    out_path.write_text(json.dumps(out, indent=1))
    print(f"wrote {out_path} from {len(docs)} parts")
    return 0


def _write(args, argv, commit, training, evals, t_start) -> None:
    out = {
        "format": "usdemo.bench.guide-eval", **commit, "software_version": __version__,
        "command": "bench/guide_eval.py " + " ".join(argv if argv is not None else sys.argv[1:]),
        "inputs": {k: (str(v) if isinstance(v, Path) else v) for k, v in vars(args).items() if k not in ("work", "json", "merge")},
        "machine": {"python": platform.python_version(), "torch": torch.__version__, "threads": args.threads,
                    "processor": platform.processor() or platform.machine()},
        "training": training, "evals": evals, "seconds": round(time.perf_counter() - t_start, 1),
    }
    args.json.parent.mkdir(parents=True, exist_ok=True)
    args.json.write_text(json.dumps(out, indent=1))


if __name__ == "__main__":
    raise SystemExit(main())
