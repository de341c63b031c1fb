"""The feasible sets D_P, D_F: every (pose, wrench) the training subjects' demonstrations held.

The paper samples its candidates from "the demonstrated experience"; here that is the
pose and wrench of every labelled, sensor-valid frame of the *training* subjects (never
a validation or held-out subject: guidance on them must not have seen them). Training
writes them into the run folder as ``guide_sets.npz`` (the format: :mod:`usdemo.model.guide_sets`; read with
``allow_pickle=False``); ``usdemo guide-sets RUN`` makes them for a run trained before.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

# the file's format is a training artefact, kept below both (training writes it, guidance reads it)
from usdemo.model.guide_sets import FILENAME, FORMAT, FORMAT_VERSION, FeasibleSet, FeasibleSetError, from_frames, write_for_run

__all__ = ["FILENAME", "FORMAT", "FORMAT_VERSION", "FeasibleSet", "FeasibleSetError", "from_frames", "load_for_run",
           "make_for_run", "run_folder", "write_for_run"]


def run_folder(checkpoint_or_run: str | Path) -> Path:
    p = Path(checkpoint_or_run)
    return p if p.is_dir() else p.parent


def load_for_run(checkpoint_or_run: str | Path) -> FeasibleSet:
    """The sets a run wrote; a run without them says how to make them."""
    folder = run_folder(checkpoint_or_run)
    path = folder / FILENAME
    if not path.is_file():
        raise FeasibleSetError(f"{folder} has no feasible sets ({FILENAME}); make them from the run's training "
                               f"subjects with `usdemo guide-sets {folder}`, or use --sampler cem or random")
    return FeasibleSet.load(path)


def make_for_run(checkpoint: str | Path, data: list[str] | None = None, labels: str | None = None) -> tuple[Path, FeasibleSet]:
    """Rebuild the sets of a finished run from its checkpoint's split (training subjects only)."""
    from usdemo.model.checkpoint import load_checkpoint
    from usdemo.model.data import collect_frames

    ckpt = load_checkpoint(checkpoint)
    config = ckpt.get("config") or {}
    train_subjects = set((ckpt.get("split") or {}).get("train_subjects") or [])
    if not train_subjects:
        raise FeasibleSetError(f"{checkpoint} does not name its training subjects; retrain it with this usdemo")
    data = list(data or config.get("data") or [])
    frames = collect_frames(data, labels or config.get("labels", "auto"))
    rows = np.flatnonzero(np.isin(frames.subject, sorted(train_subjects)))
    if not len(rows):
        raise FeasibleSetError(f"the data hold no frames of the training subjects {', '.join(sorted(train_subjects))}: "
                               "give the recordings the run was trained on")
    sets = from_frames(frames, rows)
    return sets.save(run_folder(checkpoint) / FILENAME), sets
