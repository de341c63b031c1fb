"""The capacity curve: image size and backbone against what the model must do, and what it costs on this CPU.

    nice -n 10 .venv/bin/python bench/capacity.py [--points small:32 small:64 small:96 medium:32]
        [--folds 6] [--seeds 1] [--jobs 2] [--starts-per-subject 4] [--cache DIR] [--json bench/results/capacity.json]

For every point (backbone:image size) it runs the publish's own pipeline on the same
24-subject study: ``bench/results.py --variants net4`` (grouped k-fold by subject, a warm
start per fold and seed, image-only and Net4 the same epochs after it, checkpoints chosen on
the training subjects' validation part, each fold's test subjects scored once), then
``bench/guide_eval.py --variants net4`` on the folder it trained (closed loop on every held-out
subject, the samplers, floors and oracles). Both cache every model and fold, so a stopped
curve goes on where it stopped. Per point it records, from those files:

- balanced accuracy against the votes: the mean over held-out subjects (seeds averaged) with
  its 95 % t interval;
- look-ok AUC (force-ok vs force-bad among frames that look acceptable, usdemo.model.ablation_stats);
- the pose/force sensitivity ratio of the chosen checkpoints (median, and how many reach 1/3);
- the median per-decision Spearman of Q with q* and the closed-loop success of the cem sampler;
- minutes of training per fold (the models' own training time, warm start included, over folds x seeds).

and writes them with the commit and the exact commands to --json; it prints the table. What
the curve says is for the reader of the JSON (docs/capacity.md is generated from it by
``--doc``): no sentence here is typed from a figure.
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
from scipy import stats

from _common import ROOT, git_commit  # noqa: E402

BENCH = Path(__file__).resolve().parent
DEFAULT_POINTS = ["small:32", "small:64", "small:96", "medium:32"]


def parse(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--points", nargs="+", default=DEFAULT_POINTS, metavar="BACKBONE:SIZE")
    ap.add_argument("--folds", type=int, default=6)
    ap.add_argument("--seeds", type=int, default=1)
    ap.add_argument("--jobs", type=int, default=2)
    ap.add_argument("--epochs", type=int, default=3)
    ap.add_argument("--starts-per-subject", type=int, default=4)
    ap.add_argument("--cache", type=Path, default=Path(tempfile.gettempdir()) / "usdemo-results")
    ap.add_argument("--out", type=Path, default=ROOT / "bench" / "results" / "capacity",
                    help="folder for each point's results and guidance JSON")
    ap.add_argument("--json", type=Path, default=ROOT / "bench" / "results" / "capacity.json")
    ap.add_argument("--doc", type=Path, default=None, help="also write this Markdown page from the JSON")
    ap.add_argument("--doc-only", action="store_true", help="write --doc from the existing --json and stop")
    return ap.parse_args(argv)


def _run(cmd: list) -> None:
    print("$ " + " ".join(map(str, cmd)), flush=True)
    code = subprocess.call([sys.executable, *map(str, cmd)], cwd=ROOT)
    if code:
        raise SystemExit(f"{cmd[0]} failed (exit {code}); run again to go on where it stopped")


def _mean_ci(values) -> dict:
    v = np.asarray([x for x in values if x is not None and np.isfinite(x)], float)
    if len(v) < 2:
        return {"mean": float(v.mean()) if len(v) else None, "ci95": [None, None], "n": int(len(v))}
    half = stats.t.ppf(0.975, len(v) - 1) * v.std(ddof=1) / np.sqrt(len(v))
    return {"mean": float(v.mean()), "ci95": [float(v.mean() - half), float(v.mean() + half)], "n": int(len(v))}


def point_figures(results: dict, guidance: dict, folds: int, seeds: int) -> dict:
    per_subject = results["per_subject"]["net4"]["balanced_accuracy"]
    subject_means = [float(np.mean(v)) for v in per_subject.values()]
    rows = [r for r in results["rows"] if r["model"] == "net4"]
    ratios = np.array([(r.get("sensitivity") or np.nan) / (r.get("sensitivity_spread") or np.nan) for r in rows], float)
    seconds = sum(r.get("seconds") or 0.0 for r in results["rows"])  # warm starts, image-only and Net4
    methods = {m["method"]: m for m in guidance["methods"]}
    cem = methods.get("cem") or methods.get("net4 cem") or {}
    spearman = (cem.get("spearman_q_qstar") or {}).get("median")
    return {
        "balanced_accuracy": _mean_ci(subject_means),
        "look_ok_auc": results["force_use"]["net4"]["auc"],
        "sensitivity_ratio": {"median": float(np.nanmedian(ratios)) if np.isfinite(ratios).any() else None,
                              "at_least_a_third": int(np.sum(ratios >= 1 / 3)), "runs": int(len(ratios))},
        "spearman_cem_median": spearman,
        "cem_success": {"rate": cem.get("success_rate"), "ci95": (cem.get("reachable") or {}).get("ci95"),
                        "reachable": (cem.get("counts") or {}).get("reachable")},
        "train_minutes_per_fold": round(seconds / 60.0 / max(1, folds * seeds), 2),
    }


def main(argv=None) -> int:
    args = parse(argv)
    if args.doc_only:
        if not args.doc:
            raise SystemExit("--doc-only needs --doc PAGE.md")
        args.doc.write_text(page(json.loads(args.json.read_text()), args.json))
        return 0
    sys.path.insert(0, str(BENCH))
    import results as results_script

    commit = git_commit(("usdemo", "bench"))  # before anything tracked is written
    args.out.mkdir(parents=True, exist_ok=True)
    points, commands, t_start = {}, {}, time.perf_counter()
    for point in args.points:
        backbone, size = point.split(":")
        common = ["--cache", args.cache, "--variants", "net4", "--folds", args.folds, "--seeds", args.seeds,
                  "--epochs", args.epochs, "--image-size", size, "--backbone", backbone]
        r_json, g_json = args.out / f"{backbone}-{size}.results.json", args.out / f"{backbone}-{size}.guidance.json"
        r_args = results_script.parse([str(c) for c in common])
        ablation = results_script.ablation_folder(r_args, results_script.simulation_arguments(r_args))
        t0 = time.perf_counter()
        r_cmd = [BENCH / "results.py", *common, "--jobs", args.jobs, "--json", r_json, "--no-doc"]
        _run(r_cmd)
        g_cmd = [BENCH / "guide_eval.py", "--ablation", ablation, "--variants", "net4", "--json", g_json,
                 "--starts-per-subject", args.starts_per_subject]
        _run(g_cmd)
        figures = point_figures(json.loads(r_json.read_text()), json.loads(g_json.read_text()), args.folds, args.seeds)
        figures["wall_minutes"] = round((time.perf_counter() - t0) / 60.0, 1)
        points[point] = figures
        commands[point] = [" ".join(map(str, ["python", *c])) for c in (r_cmd, g_cmd)]
        print(f"{point}: {json.dumps(figures)}", flush=True)
    doc = {"generator": "bench/capacity.py", **commit, "command": " ".join(["python", "bench/capacity.py", *(argv or sys.argv[1:])]),
           "folds": args.folds, "seeds": args.seeds, "epochs": args.epochs, "starts_per_subject": args.starts_per_subject,
           "points": points, "commands": commands, "elapsed_min": round((time.perf_counter() - t_start) / 60.0, 1)}
    args.json.parent.mkdir(parents=True, exist_ok=True)
    args.json.write_text(json.dumps(doc, indent=2) + "\n")
    print(table(doc))
    if args.doc:
        args.doc.write_text(page(doc, args.json))
    return 0


def _pct(v) -> str:
    return "n/a" if v is None else f"{100 * v:.1f}"


def table(doc: dict) -> str:
    lines = ["| backbone:size | balanced acc. (95 % CI) | look-ok AUC | sensitivity ratio (median; runs >= 1/3) "
             "| Spearman (cem, median) | cem success (reachable) | training min / fold |", "|---|---|---|---|---|---|---|"]
    for point, f in doc["points"].items():
        b = f["balanced_accuracy"]
        lo, hi = b["ci95"]
        s = f["sensitivity_ratio"]
        c = f["cem_success"]
        lines.append(f"| {point} | {_pct(b['mean'])} ({_pct(lo)} to {_pct(hi)}) | {f['look_ok_auc']:.3f} | "
                     f"{s['median']:.3f}; {s['at_least_a_third']} of {s['runs']} | "
                     f"{'n/a' if f['spearman_cem_median'] is None else format(f['spearman_cem_median'], '.2f')} | "
                     f"{_pct(c['rate'])} % [{_pct((c['ci95'] or [None])[0])}, {_pct((c['ci95'] or [None, None])[1])}] "
                     f"of {c['reachable']} | {f['train_minutes_per_fold']:.2f} |")
    return "\n".join(lines)


def page(doc: dict, source: Path) -> str:
    rel = source.relative_to(ROOT) if source.is_relative_to(ROOT) else source
    return "\n".join([
        "# Capacity: image size and backbone", "",
        f"Generated by `{doc['command']}` at commit {doc['commit'][:12]}{' (dirty)' if doc.get('dirty') else ''} "
        f"from `{rel}`; {doc['folds']} folds by subject x {doc['seeds']} seed(s), {doc['epochs']} epochs after the "
        f"warm start, Net4 (paper objective), {doc['starts_per_subject']} closed-loop starts per held-out subject. "
        "Balanced accuracy is against the merged votes, the mean of the 24 held-out subjects with its t interval; "
        "look-ok AUC and the closed loop as in [results.md](results.md) and [guidance.md](guidance.md).", "",
        table(doc), "",
        "The last column is the models' own training time (the warm start, image-only and Net4), over folds x seeds, "
        "on this 2-core machine with other work beside it. "
        f"This run of the script took {doc['elapsed_min']} min (models and folds already in the cache are read back).", ""])


if __name__ == "__main__":
    raise SystemExit(main())
