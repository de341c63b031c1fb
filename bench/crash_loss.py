"""What a SIGKILL during `usdemo record` loses: the time between the kill and the newest
sample of each stream that survived in the file.

Each trial starts `usdemo record` on the simulated rig in a subprocess, lets it record
for a random 1-4 s once data is in the file, kills it with SIGKILL, and opens the
crashed file as it is. Loss (ms) = kill time - host time of the stream's last sample in
the file. The flush interval (0.25 s) bounds it on an idle machine; a busy machine adds
the writer thread's scheduling delays. Figures, not pass/fail: the tests check only that
flushed samples survive (tests/acquire/test_recorder.py). ``--load N`` runs N CPU-bound
processes beside the recorder for the whole benchmark (a busy machine); the JSON records
them and the load average.

    .venv/bin/python bench/crash_loss.py [--trials 10] [--seed 0] [--load 2] [--json FILE]
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import random
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from _common import git_commit
from usdemo.errors import RecordingError
from usdemo.recording import Recording

STREAMS = ("video", "imu", "ft")


def _has_data(path: Path) -> bool:
    try:
        with Recording.open(path) as rec:
            return all(len(rec.stream(n).t_ns) > 0 for n in STREAMS)
    except (RecordingError, OSError, KeyError):
        return False


def trial(folder: Path, k: int, wait_s: float, args) -> dict:
    path = folder / f"kill-{k:02d}.h5"
    cmd = [sys.executable, "-m", "usdemo", "record", str(path), "--video-size", args.video_size,
           "--video-fps", str(args.video_fps), "--quiet"]
    proc = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, env=dict(os.environ))
    try:
        deadline = time.monotonic() + 120
        while not _has_data(path):
            if proc.poll() is not None or time.monotonic() > deadline:
                raise RuntimeError(f"trial {k}: the recording never started ({proc.stderr.read().decode()[-300:]})")
            time.sleep(0.05)
        time.sleep(wait_s)
        kill_ns = time.monotonic_ns()
        proc.send_signal(signal.SIGKILL)
        proc.wait(30)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait(30)
        proc.stderr.close()
    row = {"trial": k, "recorded_s_before_kill": wait_s}
    with Recording.open(path) as rec:
        t0 = int(rec.attrs["t0_monotonic_ns"])
        for name in STREAMS:
            t = rec.stream(name).t_ns
            row[f"{name}_loss_ms"] = (kill_ns - (t0 + int(t[-1]))) * 1e-6
            row[f"{name}_samples"] = int(len(t))
    path.unlink()
    return row


def _burn() -> None:
    """A CPU-bound process: the load beside the recorder."""
    x = 0
    while True:
        x = (x * 1103515245 + 12345) % 2147483648


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--trials", type=int, default=10)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--video-size", default="320x240")
    ap.add_argument("--video-fps", type=float, default=30.0)
    ap.add_argument("--load", type=int, default=0, metavar="N", help="CPU-bound processes to run beside (default 0)")
    ap.add_argument("--json", metavar="FILE", help="write the results here")
    args = ap.parse_args(argv)
    rng = random.Random(args.seed)
    rows = []
    import multiprocessing

    burners = [multiprocessing.Process(target=_burn, daemon=True) for _ in range(args.load)]
    for p in burners:
        p.start()
    load_avg = []
    try:
        with tempfile.TemporaryDirectory(prefix="usdemo-crash-") as tmp:
            for k in range(args.trials):
                rows.append(trial(Path(tmp), k, rng.uniform(1.0, 4.0), args))
                load_avg.append(os.getloadavg()[0])
                print(f"trial {k + 1}/{args.trials}: " + ", ".join(f"{n} {rows[-1][f'{n}_loss_ms']:.0f} ms" for n in STREAMS)
                      + f" (load {load_avg[-1]:.1f})", flush=True)
    finally:
        for p in burners:
            p.terminate()
            p.join(5)
    summary = {}
    print(f"\nloss at SIGKILL over {args.trials} trials (ms between the kill and the newest sample kept)")
    print(f"  {'stream':<6} {'p50':>8} {'p90':>8} {'p99':>8} {'max':>8}")
    for name in STREAMS:
        loss = np.array([r[f"{name}_loss_ms"] for r in rows])
        summary[name] = {"p50_ms": float(np.percentile(loss, 50)), "p90_ms": float(np.percentile(loss, 90)),
                         "p99_ms": float(np.percentile(loss, 99)), "max_ms": float(loss.max())}
        print(f"  {name:<6} {summary[name]['p50_ms']:8.0f} {summary[name]['p90_ms']:8.0f} "
              f"{summary[name]['p99_ms']:8.0f} {summary[name]['max_ms']:8.0f}")
    print(f"  load beside: {args.load} CPU-bound processes; 1-min load average {min(load_avg):.1f}-{max(load_avg):.1f} "
          f"on {os.cpu_count()} CPUs")
    if args.json:
        Path(args.json).write_text(json.dumps({
            "benchmark": "crash_loss", "git_commit": git_commit()["commit"], "inputs": vars(args),
            "machine": {"cpus": os.cpu_count(), "platform": platform.platform(), "load_avg": os.getloadavg(),
                        "load_avg_per_trial": load_avg, "cpu_bound_beside": args.load},
            "summary": summary, "trials": rows,
        }, indent=2))
        print(f"wrote {args.json}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
