"""The whole published set from one command: the ablation (docs/results.*), then guide-eval with its models (docs/guidance.*).

    nice -n 10 .venv/bin/python bench/publish.py [--jobs 2] [--quick] [--cache DIR] [--docs DIR] [results.py options]

Runs ``bench/results.py`` (simulate the study, train image-only and Net1-Net4 on every fold
and seed, the statistics and the ceiling, docs/results.json -> results.md), then
``bench/guide_eval.py --ablation`` on the folder it trained (docs/guidance.json), then
``bench/guidance_report.py`` (docs/guidance.md and the guidance section of
docs/performance.md). Every part is cached and resumes where it stopped: run it again after
an interruption, in this session or a later one. Prints the time each part took.
"""

from __future__ import annotations

import argparse
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from _common import ROOT  # noqa: E402

BENCH = Path(__file__).resolve().parent


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--jobs", type=int, default=2, help="training processes in parallel")
    ap.add_argument("--quick", action="store_true", help="the CI-sized run of every part (into --docs, not docs/)")
    ap.add_argument("--cache", type=Path, default=Path(tempfile.gettempdir()) / "usdemo-results")
    ap.add_argument("--docs", type=Path, default=ROOT / "docs", help="where the JSON and pages go")
    args, training = ap.parse_known_args(argv)  # the rest goes to bench/results.py (--branch-lr-scale, --seeds ...)
    if args.quick and args.docs.resolve() == (ROOT / "docs").resolve():
        raise SystemExit("--quick writes smoke figures: give --docs DIR (not the published docs/)")
    args.docs.mkdir(parents=True, exist_ok=True)
    common = ["--cache", str(args.cache)] + (["--quick"] if args.quick else [])
    sys.path.insert(0, str(BENCH))
    import results

    common += training
    r_args = results.parse(common)
    ablation = results.ablation_folder(r_args, results.simulation_arguments(r_args))
    steps = [
        ("ablation", [BENCH / "results.py", *common, "--jobs", str(args.jobs), "--json", args.docs / "results.json"]),
        ("guide-eval", [BENCH / "guide_eval.py", "--ablation", ablation, "--json", args.docs / "guidance.json"]
         + (["--quick"] if args.quick else ["--variants", *r_args.variants])),
        ("report", [BENCH / "guidance_report.py", "--eval", args.docs / "guidance.json", "--md", args.docs / "guidance.md",
                    "--performance", args.docs / "performance.md"]),
    ]
    if args.quick and not (args.docs / "performance.md").exists():
        (args.docs / "performance.md").write_text("# Performance\n")
    times = {}
    for name, cmd in steps:
        t0 = time.perf_counter()
        print(f"== {name}: {' '.join(map(str, cmd))}", flush=True)
        code = subprocess.call([sys.executable, *map(str, cmd)], cwd=ROOT)
        times[name] = time.perf_counter() - t0
        if code:
            print(f"{name} failed (exit {code}); run again to go on where it stopped", file=sys.stderr)
            return code
    print("time: " + ", ".join(f"{k} {v / 60:.1f} min" for k, v in times.items())
          + f"; {sum(times.values()) / 60:.1f} min in all")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
