"""``usdemo demo``: the whole pipeline on the simulated rig, no hardware needed.

Each stage runs the same command a user would type, so the demo is also a tour of the
CLI: record through the simulated devices, simulate a small study from the phantom,
label it with three simulated sonographers, merge the labels, measure agreement, and,
when the model is installed, train it, evaluate it on a subject it never saw and guide
on that subject (a proposal, a short closed loop against staying), or say why guidance
refuses the model.
"""

from __future__ import annotations

import importlib.util
import time
from pathlib import Path

from usdemo.errors import ConfigError


def _stage(title: str) -> None:
    print(f"\n== {title}", flush=True)


def _run(argv: list[str]) -> None:
    from usdemo.cli import main

    print("$ usdemo " + " ".join(argv), flush=True)
    code = main(argv)
    if code:
        raise ConfigError(f"demo stage `usdemo {' '.join(argv)}` failed (exit {code}); see the message above")


def _guidance(checkpoint: Path, held_out: str, subject: int) -> None:
    """Stage 5: a proposal on a frame of the held-out recording and a short closed loop against
    `stay` on the held-out phantom subject; or, where guidance refuses the model, why."""
    from usdemo.guide.scoring import check_model_for_guidance
    from usdemo.model.checkpoint import load_checkpoint

    _stage(f"5. Guidance: a proposal on a frame of SIM-{subject:02d}, then a short closed loop against `stay`")
    try:
        check_model_for_guidance(load_checkpoint(checkpoint), checkpoint)
    except ConfigError as exc:
        print(f"guidance refuses this model: {exc}", flush=True)
        print("(its Q does not yet depend on the probe's pose and force, so every candidate would score the same; "
              "see docs/model.md, The pose/force branch)", flush=True)
        return
    _run(["guide", str(checkpoint), held_out, "--frames", "10:11", "--sampler", "cem"])
    _run(["guide-eval", str(checkpoint), "--subjects", str(subject), "--starts", "6", "--steps", "4",
          "--sampler", "cem:200"])


def run(args) -> int:
    from usdemo.study import Study

    root = Path(args.folder)
    if root.exists() and any(root.iterdir()):
        raise ConfigError(f"{root}: exists and is not empty; the demo makes a new study, give another folder")
    study = Study.open(root)
    t_start = time.monotonic()
    print(f"usdemo demo: a simulated study in {study.root}")

    _stage("1. Record 5 s through the simulated rig (IMU over a pty, Net F/T over UDP, capture card)")
    live = study.recordings_dir / "SIM-01_live.h5"
    _run(["record", str(live), "--simulate", "--duration", "5", "--video-size", "320x240", "--quiet"])
    _run(["info", str(live)])

    _stage(f"2. Simulate {args.subjects} subjects x {args.seconds:g} s straight from the phantom")
    recs = []
    for k in range(1, args.subjects + 1):
        path = study.recordings_dir / f"SIM-{k:02d}_demo.h5"
        _run(["simulate", str(path), "--subject", str(k), "--seconds", str(args.seconds), "--seed", str(args.seed + k),
              "--size", "224x224", "--video-fps", str(args.video_fps)])
        recs.append(str(path))

    _stage("3. Three simulated sonographers label every frame; merge by vote; agreement")
    for rec in recs:
        _run(["labels", "simulate", rec, "--annotators", "3", "--study", str(study.root), "--seed", str(args.seed)])
    _run(["labels", "merge", *recs, "--study", str(study.root)])
    _run(["labels", "report", *recs, "--study", str(study.root), "--max-disagreements", "5"])

    if importlib.util.find_spec("usdemo.model.train") is not None and args.subjects >= 3:
        held, val = f"SIM-{args.subjects:02d}", f"SIM-{args.subjects - 1:02d}"
        _stage(f"4. Train the quality model (small CPU preset) on the others; {val} chooses the checkpoint, "
               f"{held} is held out; then evaluate on {held}, which training never saw")
        run_dir = study.runs_dir / "demo-net4"
        _run(["train", *recs[:-1], "--out", str(run_dir), "--variant", "net4", "--backbone", "small",
              "--image-size", "32", "--lr", "0.005", "--warm-start-epochs", "4", "--epochs", "6",
              "--class-weight", "balanced", "--val-subject", val])
        _run(["evaluate", str(run_dir / "best.pt"), recs[-1]])
        _guidance(run_dir / "best.pt", recs[-1], args.subjects)

    print(f"\nusdemo demo: done in {time.monotonic() - t_start:.0f} s. The study is in {study.root};"
          f" open it with `usdemo gui --study {study.root}`.")
    return 0
