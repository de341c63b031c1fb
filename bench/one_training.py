"""One training of the CPU default on the published 24-subject study, timed end to end.

    .venv/bin/python bench/one_training.py [--cache DIR] [--json bench/results/one-training.json]
        [TRAIN OPTIONS ...]

The study is bench/results.py's (24 simulated subjects x 30 s at 6 fps, 128x128, three
simulated annotators, merged votes; made into --cache if it is not there). The training
is ``usdemo train`` on every subject but the last, which chooses the checkpoint, with
the CPU defaults (``--backbone small`` and everything else as ``usdemo train`` has it);
options after the script's own go to ``usdemo train`` unchanged, so a proposed default
is timed exactly as a user would run it. Written: the wall time of the training (the
study's simulation is not counted), its epochs, the chosen epoch and its validation
figures, the machine's load before and after, and the commit, to --json.
Target: <= 10 minutes on the 2-core machine.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import sys
import tempfile
import time
from pathlib import Path

from _common import ROOT, git_commit  # noqa: E402  (this checkout's usdemo first on sys.path)
from results import simulate, study_folder  # noqa: E402

from usdemo import __version__  # noqa: E402
from usdemo.sim.version import phantom_version  # noqa: E402

TARGET_S = 600.0
STUDY = {"subjects": 24, "seconds": 30.0, "annotators": 3, "seed": 0, "size": (128, 128), "video_fps": 6.0}
QUICK_STUDY = {"subjects": 3, "seconds": 4.0, "annotators": 3, "seed": 0, "size": (48, 48), "video_fps": 4.0}
QUICK_TRAIN = ["--epochs", "1", "--warm-start-epochs", "1", "--image-size", "32"]


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--cache", type=Path, default=Path(tempfile.gettempdir()) / "usdemo-results")
    ap.add_argument("--json", type=Path, default=ROOT / "bench" / "results" / "one-training.json")
    ap.add_argument("--out", type=Path, default=None, help="the run folder (default: a new one under --cache)")
    ap.add_argument("--quick", action="store_true",
                    help="a CI-sized run of the same code (3 subjects x 4 s, 1 + 1 epochs); not the figure")
    args, train_options = ap.parse_known_args(argv)
    if args.quick and args.json == ROOT / "bench" / "results" / "one-training.json":
        raise SystemExit("--quick writes smoke figures: give --json somewhere else than bench/results/")
    study = QUICK_STUDY if args.quick else STUDY
    train_options = (QUICK_TRAIN if args.quick else []) + train_options
    commit = git_commit(("usdemo", "bench"))
    folder = study_folder(args.cache, study)
    simulate(folder, study)
    recordings = sorted(str(p) for p in (folder / "recordings").glob("*.h5"))
    val = Path(recordings[-1]).stem.split("_")[0]
    out = args.out or args.cache / f"one-training-{time.strftime('%Y%m%d-%H%M%S')}"
    options = ["--backbone", "small", "--labels", "merged", "--val-subject", val, *train_options]
    command = ["train", *recordings, "--out", str(out), *options]
    from usdemo.cli import main as usdemo

    load_before = os.getloadavg()
    t0 = time.perf_counter()
    code = usdemo(command)
    seconds = time.perf_counter() - t0
    if code:
        raise SystemExit(f"usdemo train failed (exit {code})")
    import torch

    ckpt = torch.load(out / "best.pt", map_location="cpu", weights_only=True)
    cfg = ckpt["config"]
    doc = {
        "format": "usdemo.bench.one-training", **commit, "software_version": __version__,
        "phantom_version": phantom_version(), "quick": bool(args.quick),
        "study": {**study, "size": list(study["size"]), "recordings": len(recordings), "validation": val},
        "command": "usdemo " + " ".join(["train", f"<{len(recordings)} recordings>", *options]),
        "train_options": train_options,
        "config": {k: cfg.get(k) for k in ("backbone", "image_size", "epochs", "warm_start_epochs", "batch_size", "lr",
                                           "objective", "select", "patience", "class_weight", "threads")},
        "seconds": round(seconds, 1), "target_s": TARGET_S, "met": seconds <= TARGET_S,
        "best_epoch": f"{ckpt['best']['stage']} epoch {ckpt['best']['epoch']}" if ckpt.get("best") else None, "validation": ckpt.get("best") or ckpt.get("metrics"),
        "sensitivity": ckpt.get("sensitivity"),
        "machine": {"python": platform.python_version(), "torch": torch.__version__, "cpus": os.cpu_count(),
                    "load_before": [round(x, 2) for x in load_before], "load_after": [round(x, 2) for x in os.getloadavg()]},
    }
    args.json.parent.mkdir(parents=True, exist_ok=True)
    args.json.write_text(json.dumps(doc, indent=1, default=str))
    print(f"one training: {seconds / 60:.1f} min (target <= {TARGET_S / 60:.0f} min: "
          f"{'met' if doc['met'] else 'missed'}) at load {load_before[0]:.1f}; wrote {args.json}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
