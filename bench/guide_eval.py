"""Closed-loop guidance on the phantom with the ablation's models: every subject held out in turn.

    nice -n 10 .venv/bin/python bench/guide_eval.py --ablation DIR [--starts-per-subject 12]
        [--steps 10] [--samplers paper cem] [--variants net1 net2 net3 net4] [--json docs/guidance.json]
    .venv/bin/python bench/guide_eval.py --quick --ablation DIR      # a CI-sized smoke run

DIR is the ablation folder bench/results.py trained (its seed-0 model of every fold,
trained on the annotators' merged votes, checkpoints chosen on the training subjects'
validation part). For each fold, the fold's models are evaluated together on its test
subjects, which none of them saw, on the same starts (--starts-per-subject of each
subject, the three kinds in turn): each sampler with each model's Q, random-accept per
model, the q* oracles, random and stay (usdemo.guide.closed_loop). Reachability is
decided per start before any method runs. Each fold's result is cached in --work
(keyed on the inputs and the fold's checkpoints), so a stopped run goes on where it
stopped; the folds are then merged into one summary over every start (Wilson intervals,
McNemar on the same starts) and written to --json with the git commit, the phantom
version, the runs used and the time each fold took. ``bench/guidance_report.py`` turns
it into docs/guidance.md.
"""

from __future__ import annotations

import argparse
import hashlib
import json
import platform
import sys
import time
from pathlib import Path

import torch

from _common import ROOT, git_commit  # noqa: E402  (this checkout's usdemo first on sys.path)
from results import trained_by  # noqa: E402

from usdemo import __version__  # noqa: E402
from usdemo.guide.closed_loop import EvalConfig, good_views_summary, guide_eval, summarize  # noqa: E402
from usdemo.guide.geometry import Bound  # noqa: E402
from usdemo.jobs import run_to_end  # noqa: E402
from usdemo.sim.version import phantom_version  # noqa: E402

QUICK = {"starts_per_subject": 3, "good_starts_per_subject": 2, "steps": 2, "samplers": ["paper:100", "cem:100"], "reach_n": 200, "frame_size": (48, 48),
         "variants": ["net4"], "demo_seconds": 30.0}


def subject_number(pseudonym: str) -> int:
    """The phantom's subject number from its pseudonym (SIM-05 -> 5)."""
    try:
        return int(str(pseudonym).rsplit("-", 1)[1])
    except (IndexError, ValueError):
        raise SystemExit(f"{pseudonym!r} is not a phantom subject (SIM-NN): guide-eval runs on simulated subjects only") from None


def folds_of(ablation: Path, variants: list[str]) -> list[dict]:
    """Per fold of the ablation: its test subjects and the seed-0 checkpoint of each variant."""
    folds = []
    for run_dir in sorted(ablation.glob("run-[0-9]*")):
        seed_dir = run_dir / "seed-0" if (run_dir / "seed-0").is_dir() else run_dir
        checkpoints, subjects = {}, None
        for v in variants:
            row_path = seed_dir / v / "row.json"
            if not row_path.exists():
                raise SystemExit(f"{seed_dir / v} has no finished model: finish the ablation first (bench/results.py)")
            row = json.loads(row_path.read_text())
            tested = tuple(sorted(row["val_subject"].split(",")))
            if subjects is not None and tested != subjects:
                raise SystemExit(f"{run_dir}: its models were tested on different subjects")
            subjects = tested
            checkpoints[v] = str(seed_dir / v / "best.pt")
        folds.append({"run": run_dir.name, "subjects": list(subjects), "checkpoints": checkpoints})
    if not folds:
        raise SystemExit(f"{ablation} holds no ablation folds (run-NN): run bench/results.py first")
    seen = [s for f in folds for s in f["subjects"]]
    if len(seen) != len(set(seen)):
        raise SystemExit(f"{ablation}: folds share test subjects; every subject must be held out once")
    return folds


def fold_key(args, fold: dict) -> str:
    stamp = {v: Path(c).stat().st_mtime_ns for v, c in fold["checkpoints"].items()}
    key = {"inputs": {k: v for k, v in inputs(args).items()}, "fold": fold, "stamp": stamp,
           "phantom": phantom_version()}
    return hashlib.sha256(json.dumps(key, sort_keys=True, default=str).encode()).hexdigest()[:12]


def inputs(args) -> dict:
    return {"starts_per_subject": args.starts_per_subject, "steps": args.steps, "samplers": list(args.samplers),
            "variants": list(args.variants), "n": args.n, "bound_deg": args.bound_deg, "bound_force": args.bound_force,
            "seed": args.seed, "reach_n": args.reach_n, "frame_size": list(args.frame_size),
            "demo_seconds": args.demo_seconds, "good_starts_per_subject": args.good_starts_per_subject}


def run_fold(args, fold: dict) -> dict:
    cache = args.work / f"{fold['run']}-{fold_key(args, fold)}.json"
    if cache.exists():
        print(f"{fold['run']}: read back {cache.name}", flush=True)
        return json.loads(cache.read_text())
    variants = list(fold["checkpoints"])
    subjects = tuple(subject_number(s) for s in fold["subjects"])
    cfg = EvalConfig(checkpoint=fold["checkpoints"][variants[0]], more_checkpoints=tuple(fold["checkpoints"][v] for v in variants[1:]),
                     subjects=subjects, starts=args.starts_per_subject * len(subjects), steps=args.steps,
                     samplers=tuple(args.samplers), n=args.n, bound=Bound(args.bound_deg, args.bound_force),
                     seed=args.seed, frame_size=tuple(args.frame_size), reach_n=args.reach_n,
                     demo_seconds=args.demo_seconds, good_starts=args.good_starts_per_subject * len(subjects))
    t0 = time.perf_counter()
    last = [0.0]

    def show(event):
        if event.kind == "step" and time.perf_counter() - last[0] > 30:
            last[0] = time.perf_counter()
            print(f"{fold['run']}: start {event.step}/{event.steps}, {event.message}", flush=True)

    result = run_to_end(guide_eval(cfg), show)
    result["fold"] = {**fold, "seconds": round(time.perf_counter() - t0, 1)}
    args.work.mkdir(parents=True, exist_ok=True)
    cache.write_text(json.dumps(result))
    print(f"{fold['run']}: {cfg.starts} starts in {result['fold']['seconds']:.0f} s", flush=True)
    return result


def merged(results: list[dict], variants: list[str], samplers: list[str]) -> dict:
    """One summary over every fold's starts (the methods are the same in every fold)."""
    labels = [m["method"] for m in results[0]["methods"]]
    described = [{k: m[k] for k in ("method", "sampler", "n", "scorer", "model")} for m in results[0]["methods"]]
    starts = [s | {"fold": r["fold"]["run"]} for r in results for s in r["starts_detail"]]
    records = {label: [rec for r in results for rec in r["records"][label]] for label in labels}
    multi = len(variants) > 1
    name = (lambda v, s: f"{v} {s}") if multi else (lambda v, s: s)
    compare = []
    for v in variants:
        for s in samplers:
            compare += [(name(v, s), "stay"), (name(v, s), "random"), (name(v, s), name(v, "random-accept"))]
            compare.append((name(v, s), "oracle" if len(samplers) == 1 else f"oracle-{s}"))
    for s in samplers:
        compare += [(name("net4", s), name(v, s)) for v in variants if v != "net4" and "net4" in variants]
    summary = summarize(starts, records, described, compare)
    good = [s | {"fold": r["fold"]["run"]} for r in results for s in (r.get("good_views") or {}).get("starts", [])]
    good_records = {label: [rec for r in results for rec in r["good_views"]["records"][label]] for label in labels} if good else {}
    summary["good_views"] = {"starts": good, "records": good_records,
                             "summary": good_views_summary(good, good_records) if good else []}
    return {"starts_detail": starts, **summary,
            "records": {k: [{f: v for f, v in r.items() if f != "seconds"} for r in rs] for k, rs in records.items()}}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--ablation", type=Path, required=True, help="the ablation folder bench/results.py trained")
    ap.add_argument("--work", type=Path, default=None, help="per-fold cache (default: ABLATION/guide-eval)")
    ap.add_argument("--json", type=Path, default=ROOT / "docs" / "guidance.json")
    ap.add_argument("--starts-per-subject", type=int, default=12)
    ap.add_argument("--steps", type=int, default=10)
    ap.add_argument("--samplers", nargs="+", default=["paper", "cem"])
    ap.add_argument("--variants", nargs="+", default=["net1", "net2", "net3", "net4"])
    ap.add_argument("--n", type=int, default=1000, help="candidates per decision")
    ap.add_argument("--bound-deg", type=float, default=10.0)
    ap.add_argument("--bound-force", type=float, default=3.0)
    ap.add_argument("--reach-n", type=int, default=4000, help="q* evaluations of the reachability search per start")
    ap.add_argument("--frame-size", type=int, nargs=2, default=(128, 128), metavar=("H", "W"),
                    help="rendered frame size: the study's (the models saw frames of this size)")
    ap.add_argument("--demo-seconds", type=float, default=120.0,
                    help="length of the demonstration whose good views the starts spoil, per subject")
    ap.add_argument("--good-starts-per-subject", type=int, default=6,
                    help="probes already in a good view per subject: one decision each (should be stay)")
    ap.add_argument("--threads", type=int, default=1)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--only", nargs="+", metavar="RUN", default=None,
                    help="evaluate only these folds (run-NN) into the cache and stop: a second process can share the work")
    ap.add_argument("--quick", action="store_true", help="a CI-sized run: " + ", ".join(f"{k} {v}" for k, v in QUICK.items()))
    args = ap.parse_args(argv)
    if args.quick:
        for k, v in QUICK.items():
            setattr(args, k, v)
    args.work = args.work or args.ablation / "guide-eval"
    torch.set_num_threads(args.threads)
    commit = git_commit(("usdemo", "bench"))  # the code that runs: taken before anything else
    t_start = time.perf_counter()
    folds = folds_of(args.ablation, list(args.variants))
    if args.only:
        unknown = sorted(set(args.only) - {f["run"] for f in folds})
        if unknown:
            raise SystemExit(f"{args.ablation} has no fold {', '.join(unknown)}")
        for fold in reversed(folds):  # from the end: a process running every fold meets it in the middle
            if fold["run"] in args.only:
                run_fold(args, fold)
        print(f"cached {', '.join(args.only)} in {args.work}; run without --only to merge every fold")
        return 0
    results = [run_fold(args, fold) for fold in folds]
    ablation_doc = {}
    commits_file = args.ablation / "COMMITS"
    out = {
        "format": "usdemo.bench.guide-eval-folds", **commit, "phantom_version": phantom_version(),
        "software_version": __version__,
        "command": "bench/guide_eval.py " + " ".join(argv if argv is not None else sys.argv[1:]),
        "inputs": inputs(args), "quick": bool(args.quick),
        "machine": {"python": platform.python_version(), "torch": torch.__version__, "threads": args.threads,
                    "processor": platform.processor() or platform.machine()},
        "ablation": {"folder": args.ablation.name, **ablation_doc,
                     "opened_by_commits": commits_file.read_text().split() if commits_file.exists() else [],
                     "trained_by_commits": trained_by(args.ablation)},
        "folds": [{"run": r["fold"]["run"], "subjects": r["fold"]["subjects"], "seconds": r["fold"]["seconds"],
                   "starts": r["starts"], "checkpoints": {v: str(Path(c).relative_to(args.ablation))
                                                          for v, c in r["fold"]["checkpoints"].items()}}
                  for r in results],
        "bound": results[0]["bound"], "threshold": results[0]["threshold"],
        "start_distribution": results[0]["start_distribution"], "execution_noise": results[0]["execution_noise"],
        "reachability": results[0]["reachability"], "success": results[0]["success"], "steps": args.steps,
        "backbone": results[0]["backbone"],
        **merged(results, list(args.variants), list(args.samplers)),
        "seconds": round(time.perf_counter() - t_start, 1),
        "fold_seconds_sum": round(sum(r["fold"]["seconds"] for r in results), 1),
    }
    args.json.parent.mkdir(parents=True, exist_ok=True)
    args.json.write_text(json.dumps(out, indent=1))
    first = out["methods"][0]
    print(f"{len(out['starts_detail'])} starts, {first['counts']['reachable']} reachable; "
          + ", ".join(f"{m['method']} {100 * (m['success_rate'] or 0):.0f}%" for m in out["methods"]))
    print(f"wrote {args.json} ({out['seconds'] / 60:.1f} min)")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
