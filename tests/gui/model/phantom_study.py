"""A tiny study made with the phantom, for the Model tab's tests: three subjects, 12 s each, labelled by
three simulated annotators and merged (one recording left unlabelled), and one tiny trained run."""

from __future__ import annotations

from pathlib import Path

from usdemo.study import Study


def make_study(root: Path, subjects=(1, 2, 3), seconds: float = 12.0, size=(64, 64), fps: float = 3.0,
               unlabelled: bool = True) -> Study:
    from usdemo.annotate import LabelStore, RecordingRef, VoteRule, merge_and_save
    from usdemo.jobs import run_to_end
    from usdemo.sim.annotators import simulate_annotators
    from usdemo.sim.record import SimulateConfig, simulate_recording

    study = Study.open(root)
    paths = []
    for k in subjects:
        path = study.recordings_dir / f"SIM-{k:02d}_scan.h5"
        run_to_end(simulate_recording(path, SimulateConfig(subject=k, seconds=seconds, seed=k, size=size,
                                                           video_fps=fps, imu_hz=50.0, ft_hz=100.0)))
        paths.append(path)
    items = []
    for path in paths:
        simulate_annotators(path, n=3, seed=0, study=study.root)
        items.append((RecordingRef.from_recording(path), LabelStore.for_study(study.root)))
    merge_and_save(items, "vote", VoteRule())
    if unlabelled:  # an imported recording nobody has labelled: not the phantom's, so it has no truth either
        from usdemo.recording import RecordingWriter
        import numpy as np

        path = study.recordings_dir / "EXT-01_import.h5"
        t = np.arange(5, dtype=np.int64) * 100_000_000
        with RecordingWriter(path, subject="EXT-01", frame_shape=(16, 16)) as w:
            w.append("video", np.zeros((5, 16, 16, 3), np.uint8), t)
    return study


def tiny_config(study: Study, out: Path, data=None):
    from usdemo.model import TrainConfig

    recordings = data or [str(p) for p in study.recordings() if p.name.startswith("SIM")]
    return TrainConfig(data=recordings, out=str(out), backbone="small", image_size=32, epochs=2, warm_start_epochs=1,
                       batch_size=8, tensorboard=False, num_workers=0, val_subject="SIM-03")
