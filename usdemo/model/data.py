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
# The causal per-recording force reference (docs/model.md, "Force reference"): the median
# Fz over REFERENCE_S seconds that start REFERENCE_DELAY_S after the first stable contact
# (Fz above CONTACT_N for STABLE_S). Only the session's first seconds are read: a
# statistic of the whole session would leak the labels through how long the
# sonographer held good views.
CONTACT_N = 1.0
STABLE_S = 0.5
REFERENCE_DELAY_S = 1.0
REFERENCE_S = 2.0


def force_reference(t_ns: np.ndarray, fz: np.ndarray) -> float:
    """The recording's force reference in N, or NaN where the probe never settled."""
    t = (np.asarray(t_ns, dtype=np.float64) - float(t_ns[0])) / 1e9 if len(t_ns) else np.zeros(0)
    fz = np.asarray(fz, dtype=np.float64)
    touching = fz > CONTACT_N
    start = None
    run_start = None
    for i, on in enumerate(touching):
        if on and run_start is None:
            run_start = t[i]
        elif not on:
            run_start = None
        if run_start is not None and t[i] - run_start >= STABLE_S:
            start = run_start
            break
    if start is None:
        return float("nan")
    window = (t >= start + REFERENCE_DELAY_S) & (t < start + REFERENCE_DELAY_S + REFERENCE_S)
    return float(np.median(fz[window])) if np.any(window) else float("nan")


@dataclasses.dataclass(frozen=True)
class SourceInfo:
    """One recording that contributed samples."""

    path: str
    session_id: str
    subject: str
    n_frames: int
    label_source: str  # "merged" or "sim"
    reference_n: float = float("nan")  # causal force reference (force_reference)


@dataclasses.dataclass
class LabelledFrames:
    """Table of samples; row i is frame ``frame[i]`` of recording ``sources[source[i]]``."""

    sources: list[SourceInfo]
    source: np.ndarray  # (N,) int32
    frame: np.ndarray  # (N,) int64
    pose: np.ndarray  # (N, 4) float32, w >= 0
    wrench: np.ndarray  # (N, 6) float32; (N, 7) with the relative force Fz / reference appended
    label: np.ndarray  # (N,) int64 in {0, 1}: what the model learns from
    truth: np.ndarray | None = None  # (N,) int64 phantom truth label, -1 where not simulated
    q_image: np.ndarray | None = None  # (N,) float32 the part of q* the image shows, NaN where not simulated

    def __post_init__(self):
        n = len(self.source)
        self.source = np.asarray(self.source, dtype=np.int32)
        self.frame = np.asarray(self.frame, dtype=np.int64)
        self.pose = canonical_quaternions(np.asarray(self.pose, dtype=np.float32).reshape(n, 4))
        self.wrench = np.asarray(self.wrench, dtype=np.float32).reshape(n, -1)
        self.label = np.asarray(self.label, dtype=np.int64)
        self.truth = np.full(n, -1, np.int64) if self.truth is None else np.asarray(self.truth, dtype=np.int64)
        self.q_image = (np.full(n, np.nan, np.float32) if self.q_image is None
                        else np.asarray(self.q_image, dtype=np.float32))
        if not (len(self.frame) == len(self.label) == len(self.truth) == len(self.q_image) == n):
            raise ValueError("LabelledFrames columns differ in length")

    def subset(self, rows) -> LabelledFrames:
        """The rows ``rows`` (sources kept as they are)."""
        rows = np.asarray(rows, dtype=np.int64)
        return LabelledFrames(self.sources, self.source[rows], self.frame[rows], self.pose[rows], self.wrench[rows],
                              self.label[rows], self.truth[rows], self.q_image[rows])

    def with_force_reference(self) -> LabelledFrames:
        """A copy whose wrench has a 7th column: Fz over the recording's force reference.

        Where a recording has no reference (the probe never settled) the column is 1.
        """
        if self.wrench.shape[1] != 6:
            return self
        ref = np.array([s.reference_n for s in self.sources], dtype=np.float64)[self.source]
        ratio = np.where(np.isfinite(ref) & (ref > 0), self.wrench[:, 2] / np.where(ref > 0, ref, 1.0), 1.0)
        wrench = np.column_stack([self.wrench, ratio.astype(np.float32)])
        return dataclasses.replace(self, wrench=wrench)

    @property
    def force_only_bad(self) -> np.ndarray:
        """Frames that look acceptable (the image's part of q* >= 0.5) but are bad by the truth."""
        return (self.q_image >= 0.5) & (self.truth == 0)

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
        wrench = np.asarray(wrench, dtype=np.float64).reshape(len(pose), -1)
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


def _sim_frame_truth(rec, name: str) -> np.ndarray | None:
    video = (rec.sim_truth() or {}).get("video")
    if isinstance(video, dict) and name in video:
        return np.asarray(video[name])
    return None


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
    wrench = np.asarray(fs.wrench, dtype=np.float32)
    reference = force_reference(np.asarray(fs.t_ns)[fs.force_valid], wrench[np.asarray(fs.force_valid, bool), 2])
    info = SourceInfo(str(path), str(rec.session_id), str(rec.subject), int(rec.n_frames), label_source, reference)
    truth = _sim_frame_truth(rec, "label")
    q_image = _sim_frame_truth(rec, "q_image")
    columns = {
        "frame": index[keep],
        "pose": np.asarray(fs.quat, dtype=np.float32)[keep],
        "wrench": wrench[keep],
        "label": y[keep],
        "truth": (np.asarray(truth)[index].astype(np.int64) if truth is not None and len(truth) >= rec.n_frames
                  else np.full(len(index), -1, np.int64))[keep],
        "q_image": (np.asarray(q_image)[index].astype(np.float32) if q_image is not None and len(q_image) >= rec.n_frames
                    else np.full(len(index), np.nan, np.float32))[keep],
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
