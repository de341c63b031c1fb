"""The demonstrated states a run keeps for guidance: ``RUN/guide_sets.npz``.

Every (pose, wrench) the *training* subjects' demonstrations held, with its label: the
feasible sets D_P, D_F that guidance samples from (:mod:`usdemo.guide.feasible` reads
them). The file is a training artefact, so its format lives here, below both training
and guidance: training writes it without reaching up into the guide package.
Plain arrays, read with ``allow_pickle=False``.
"""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path

import numpy as np

from usdemo.errors import UsdemoError

FILENAME = "guide_sets.npz"
FORMAT = "usdemo.guide-sets"
FORMAT_VERSION = 1


class FeasibleSetError(UsdemoError):
    """A run's feasible sets are missing, unreadable or do not fit the question."""


@dataclasses.dataclass(frozen=True)
class FeasibleSet:
    """D_P (K, 4) wxyz with w >= 0 and D_F (K, 6), with the good/bad label of each sample."""

    pose: np.ndarray
    wrench: np.ndarray
    label: np.ndarray
    subjects: tuple[str, ...]  # the training subjects they came from

    def __post_init__(self):
        pose = np.asarray(self.pose, dtype=np.float64).reshape(-1, 4)
        pose = pose / np.linalg.norm(pose, axis=1, keepdims=True)
        pose[pose[:, 0] < 0] *= -1.0
        object.__setattr__(self, "pose", pose)
        object.__setattr__(self, "wrench", np.asarray(self.wrench, dtype=np.float64).reshape(-1, 6))
        object.__setattr__(self, "label", np.asarray(self.label, dtype=np.int8).reshape(-1))
        object.__setattr__(self, "subjects", tuple(str(s) for s in self.subjects))
        if not (len(self.pose) == len(self.wrench) == len(self.label)):
            raise ValueError("feasible set columns differ in length")

    def __len__(self) -> int:
        return len(self.pose)

    def describe(self) -> dict:
        return {"samples": len(self), "good": int(np.sum(self.label == 1)), "subjects": list(self.subjects)}

    def save(self, path: str | Path) -> Path:
        path = Path(path)
        meta = json.dumps({"format": FORMAT, "format_version": FORMAT_VERSION, "subjects": list(self.subjects)})
        tmp = path.with_name(path.name + ".tmp.npz")
        np.savez_compressed(tmp, pose=self.pose.astype(np.float32), wrench=self.wrench.astype(np.float32),
                            label=self.label, meta=np.array(meta))
        tmp.replace(path)
        return path

    @classmethod
    def load(cls, path: str | Path) -> FeasibleSet:
        path = Path(path)
        try:
            with np.load(path, allow_pickle=False) as z:
                meta = json.loads(str(z["meta"]))
                if meta.get("format") != FORMAT:
                    raise FeasibleSetError(f"{path} is not a usdemo feasible-set file")
                return cls(z["pose"], z["wrench"], z["label"], tuple(meta.get("subjects", ())))
        except FeasibleSetError:
            raise
        except (OSError, KeyError, ValueError) as exc:
            raise FeasibleSetError(f"{path} is not a readable feasible-set file ({type(exc).__name__}); "
                                   f"remake it with `usdemo guide-sets {path.parent}`") from None


def from_frames(frames, rows: np.ndarray) -> FeasibleSet:
    """The sets from rows of a :class:`usdemo.model.data.LabelledFrames` (the training rows)."""
    rows = np.asarray(rows, dtype=np.int64)
    subjects = sorted(set(frames.subject[rows].tolist())) if len(rows) else []
    # the sets hold measured 6-axis wrenches (a force-reference column, if any, is the model's input, not a pose)
    return FeasibleSet(frames.pose[rows], frames.wrench[rows, :6], frames.label[rows], tuple(subjects))


def write_for_run(out: str | Path, frames, train_rows: np.ndarray) -> Path:
    """Training's one call: write the training rows' sets into the run folder."""
    return from_frames(frames, train_rows).save(Path(out) / FILENAME)
