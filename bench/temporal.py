"""Temporal calibration on the live simulated rig: the error of the video lag that
`calibrate-time` finds against the latency injected into the simulated capture card.

Each trial records the periodic rocking through the simulated devices (real time, the
same chain as `usdemo record --sim-motion periodic --sim-video-latency-ms L`) and runs
the calibration on the file. The error depends on how busy the machine is (the devices'
threads are scheduled like any others), so this is a figure, not a test: the test
(tests/acquire/test_temporal.py) checks only that the injected lag is found.

    .venv/bin/python bench/temporal.py [--trials 3] [--latency-ms 40] [--seconds 10] [--json FILE]
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import tempfile
from pathlib import Path

import numpy as np

from _common import git_commit
from usdemo.acquire.recorder import Recorder
from usdemo.acquire.rig import simulated_config
from usdemo.rig import build_rig
from usdemo.acquire.temporal import calibrate_recording


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--trials", type=int, default=3)
    ap.add_argument("--latency-ms", type=float, default=40.0)
    ap.add_argument("--seconds", type=float, default=10.0)
    ap.add_argument("--json", metavar="FILE")
    args = ap.parse_args(argv)
    rows = []
    with tempfile.TemporaryDirectory(prefix="usdemo-temporal-") as tmp:
        for k in range(args.trials):
            cfg = simulated_config(video_size=(160, 120), video_fps=30.0, motion="periodic", seed=k)
            cfg.devices["video"]["latency_ms"] = args.latency_ms
            path = Path(tmp) / f"rock-{k}.h5"
            with build_rig(cfg) as rig:
                for _ in Recorder(path, rig.devices, subject="SIM-01", truth=rig.truth, preroll_s=1.0).run(
                        duration_s=args.seconds):
                    pass
            est = calibrate_recording(path)
            rows.append({"trial": k, "lag_ms": est.lag_ms, "error_ms": est.lag_ms - args.latency_ms,
                         "correlation": est.correlation, "load_avg_1min": os.getloadavg()[0]})
            print(f"trial {k + 1}/{args.trials}: lag {est.lag_ms:.2f} ms (error {rows[-1]['error_ms']:+.2f} ms), "
                  f"correlation {est.correlation:.3f}, load {rows[-1]['load_avg_1min']:.1f}", flush=True)
    err = np.abs([r["error_ms"] for r in rows])
    summary = {"abs_error_ms_median": float(np.median(err)), "abs_error_ms_max": float(err.max()),
               "correlation_min": float(min(r["correlation"] for r in rows))}
    print(f"\n|error| median {summary['abs_error_ms_median']:.2f} ms, max {summary['abs_error_ms_max']:.2f} ms; "
          f"lowest correlation {summary['correlation_min']:.3f} over {args.trials} trials")
    if args.json:
        Path(args.json).write_text(json.dumps({
            "benchmark": "temporal", "git_commit": git_commit()["commit"], "inputs": vars(args),
            "machine": {"cpus": os.cpu_count(), "platform": platform.platform()},
            "summary": summary, "trials": rows}, indent=2))
        print(f"wrote {args.json}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
