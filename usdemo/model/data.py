"""The labelled samples the model learns from: one per labelled frame of the recordings.

A sample is (S, P, F, y): the frame, the IMU quaternion at the frame's time (canonical
sign, w >= 0), the wrench at the frame's time, and the good/bad label. This module
collects the table of samples (everything but the pixels, which
:mod:`usdemo.model.frames` reads lazily) and the pose/force normalization statistics.
"""

from __future__ import annotations

import dataclasses
import hashlib
from pathlib import Path

import numpy as np

from usdemo.errors import ConfigError, RecordingError
from usdemo.quaternion import canonical as canonical_quaternions

LABEL_SOURCES = ("auto", "merged", "sim")


@dataclasses.dataclass(frozen=True)
class SourceInfo:
    """One recording that contributed samples."""

    path: str
    session_id: str
    subject: str
    n_frames: int
    label_source: str  # "merged" or "sim"


@dataclasses.dataclass
class LabelledFrames:
    """Table of samples; row i is frame ``frame[i]`` of recording ``sources[source[i]]``."""

    sources: list[SourceInfo]
    source: np.ndarray  # (N,) int32
    frame: np.ndarray  # (N,) int64
    pose: np.ndarray  # (N, 4) float32, w >= 0
    wrench: np.ndarray  # (N, 6) float32
    label: np.ndarray  # (N,) int64 in {0, 1}

    def __post_init__(self):
        n = len(self.source)
        self.source = np.asarray(self.source, dtype=np.int32)
        self.frame = np.asarray(self.frame, dtype=np.int64)
        self.pose = canonical_quaternions(np.asarray(self.pose, dtype=np.float32).reshape(n, 4))
        self.wrench = np.asarray(self.wrench, dtype=np.float32).reshape(n, 6)
        self.label = np.asarray(self.label, dtype=np.int64)
        if not (len(self.frame) == len(self.label) == n):
            raise ValueError("LabelledFrames columns differ in length")

    def __len__(self) -> int:
        return len(self.source)

    @property
    def subject(self) -> np.ndarray:
        """Subject pseudonym of every sample (the grouping for per-subject splits)."""
        names = np.array([s.subject for s in self.sources], dtype=object)
        return names[self.source]

    def subjects(self) -> list[str]:
        return sorted({s.subject for s in self.sources})

    def positive_rate(self) -> float:
        return float(self.label.mean()) if len(self) else float("nan")

    def fingerprint(self) -> str:
        """Identifies the data (recordings and labels), so ``--resume`` can check it is the same."""
        h = hashlib.sha256()
        for s in self.sources:
            h.update(f"{s.session_id}|{s.subject}|{s.n_frames};".encode())
        for arr in (self.source, self.frame, self.label):
            h.update(np.ascontiguousarray(arr).tobytes())
        return h.hexdigest()[:16]


@dataclasses.dataclass(frozen=True)
class Normalization:
    """Per-component mean/std of pose and wrench on the training split."""

    pose_mean: tuple[float, ...]
    pose_std: tuple[float, ...]
    wrench_mean: tuple[float, ...]
    wrench_std: tuple[float, ...]

    # A component that barely moves in the training data (e.g. a torque axis) must not
    # be blown up to unit variance: its std is floored.
    MIN_STD = {"pose": 1e-3, "wrench": 1e-2}

    @classmethod
    def fit(cls, pose: np.ndarray, wrench: np.ndarray) -> Normalization:
        if len(pose) == 0:
            raise ConfigError("the training split has no samples: check the labels and the split")
        pose = canonical_quaternions(np.asarray(pose, dtype=np.float64).reshape(-1, 4))
        wrench = np.asarray(wrench, dtype=np.float64).reshape(-1, 6)
        return cls(
            tuple(float(v) for v in pose.mean(0)),
            tuple(float(v) for v in np.maximum(pose.std(0), cls.MIN_STD["pose"])),
            tuple(float(v) for v in wrench.mean(0)),
            tuple(float(v) for v in np.maximum(wrench.std(0), cls.MIN_STD["wrench"])),
        )

    @classmethod
    def identity(cls) -> Normalization:
        return cls((0.0,) * 4, (1.0,) * 4, (0.0,) * 6, (1.0,) * 6)

    def to_dict(self) -> dict:
        return {k: list(v) for k, v in dataclasses.asdict(self).items()}

    @classmethod
    def from_dict(cls, d: dict) -> Normalization:
        try:
            return cls(*(tuple(float(x) for x in d[k]) for k in ("pose_mean", "pose_std", "wrench_mean", "wrench_std")))
        except (KeyError, TypeError, ValueError):
            raise ConfigError("the checkpoint's normalization statistics are missing or malformed") from None


def expand_sources(data: list[str] | tuple[str, ...]) -> list[tuple[Path, Path | None]]:
    """(recording, study) pairs: recordings named directly (their study is their own
    folder) and every ``*.h5`` under a study folder (sorted; that folder is their study)."""
    if not data:
        raise ConfigError("no DATA given: name recordings (.h5) or a study folder")
    found: dict[Path, Path | None] = {}
    for item in data:
        p = Path(item)
        if p.is_dir():
            files = sorted(q for q in p.rglob("*.h5") if q.is_file())
            if not files:
                raise ConfigError(f"study folder {p} holds no recordings (*.h5)")
            for q in files:
                found.setdefault(q.resolve(), p.resolve())
        elif p.is_file():
            found.setdefault(p.resolve(), None)
        else:
            raise ConfigError(f"{p} does not exist: name recordings (.h5) or a study folder")
    return list(found.items())


def _merged_labels(path: Path, session_id: str, study: Path | None) -> np.ndarray | None:
    """The annotators' merged labels for a recording, or None where none were merged yet."""
    try:
        from usdemo.annotate import load_merged_labels
        from usdemo.annotate.merged import MERGED_JSON
        from usdemo.annotate.store import LabelStore
    except ImportError:
        return None
    store = LabelStore.for_recording(path, study)
    if not (store.folder(session_id) / MERGED_JSON).is_file():
        return None
    return np.asarray(load_merged_labels(path, study))


def _sim_labels(rec) -> np.ndarray | None:
    truth = rec.sim_truth()
    if not truth:
        return None
    video = truth.get("video")
    if isinstance(video, dict) and "label" in video:
        return np.asarray(video["label"])
    return np.asarray(truth["label"]) if "label" in truth else None


def frame_labels(rec, path: Path, source: str, study: Path | None = None) -> tuple[np.ndarray, str]:
    """Per-frame labels (1 good, 0 bad, anything else undecided) and where they came from."""
    if source not in LABEL_SOURCES:
        raise ConfigError(f"unknown label source {source!r}: choose one of {', '.join(LABEL_SOURCES)}")
    if source in ("auto", "merged"):
        merged = _merged_labels(path, str(rec.session_id), study)
        if merged is not None:
            return merged, "merged"
        if source == "merged":
            raise ConfigError(f"{path.name} has no merged labels: label it and run 'usdemo labels merge', or use labels 'auto'")
    truth = _sim_labels(rec)
    if truth is not None:
        return truth, "sim"
    if source == "sim":
        raise ConfigError(f"{path.name} is not a simulated recording: it has no /sim truth labels; use labels 'merged'")
    raise ConfigError(f"{path.name} has no labels: no merged annotations and no simulated truth; label it and run 'usdemo labels merge'")


def samples_of_recording(rec, path: Path, labels: str = "auto", study: Path | None = None) -> tuple[SourceInfo, dict]:
    """The labelled, sensor-valid frames of one open recording."""
    absent = [what for what, name in (("probe pose (imu)", "imu"), ("contact force (ft)", "ft")) if name not in rec.streams]
    if absent:
        raise RecordingError(f"{path.name} has no {' and no '.join(absent)} stream (a video-only recording, e.g. an "
                             "imported DICOM cine): the quality model needs image, pose and force; leave it out of DATA")
    values, label_source = frame_labels(rec, path, labels, study)
    if len(values) < rec.n_frames:
        raise RecordingError(f"{path.name}: labels cover {len(values)} frames, the video has {rec.n_frames}; merge the labels again")
    fs = rec.frame_samples()
    index = np.asarray(fs.index, dtype=np.int64)
    y = np.asarray(values)[index].astype(np.int64)
    keep = np.asarray(fs.valid, dtype=bool) & ((y == 0) | (y == 1))
    info = SourceInfo(str(path), str(rec.session_id), str(rec.subject), int(rec.n_frames), label_source)
    columns = {
        "frame": index[keep],
        "pose": np.asarray(fs.quat, dtype=np.float32)[keep],
        "wrench": np.asarray(fs.wrench, dtype=np.float32)[keep],
        "label": y[keep],
    }
    return info, columns


def collect_frames(data, labels: str = "auto", opener=None) -> LabelledFrames:
    """Build the sample table from recordings and/or study folders.

    ``opener(path)`` returns an open recording (a context manager); the default is
    :meth:`usdemo.recording.Recording.open`.
    """
    if opener is None:
        from usdemo.recording import Recording

        opener = Recording.open
    sources: list[SourceInfo] = []
    parts: list[dict] = []
    for path, study in expand_sources(list(data)):
        with opener(path) as rec:
            info, columns = samples_of_recording(rec, path, labels, study)
        if len(columns["frame"]) == 0:
            continue
        columns["source"] = np.full(len(columns["frame"]), len(sources), dtype=np.int32)
        sources.append(info)
        parts.append(columns)
    if not parts:
        raise ConfigError("the DATA hold no labelled frames (every frame is unlabelled or undecided)")
    return LabelledFrames(sources=sources, **{k: np.concatenate([p[k] for p in parts]) for k in parts[0]})
