"""Reading a recording: usdemo's only way into a recording file.

:meth:`Recording.open` checks that the file is a usdemo recording this version can
read and that every stream it lists is there, and fails with one line naming the file
and the problem otherwise. Sample data stays on disk (``Stream.data`` is the h5py
dataset) until asked for; times are loaded when a stream is first used.

A stream's length is the shortest of its datasets: a file cut off by a crash may have
extended one dataset of a stream and not yet the next.
"""

from __future__ import annotations

import dataclasses
import functools
import json
from pathlib import Path
from typing import Any, Mapping, NamedTuple

import h5py
import numpy as np

from usdemo.errors import RecordingError
from usdemo.recording import interp
from usdemo.recording._open import open_h5
from usdemo.recording.schema import FORMAT, FORMAT_VERSION, KNOWN_STREAMS, REQUIRED_ROOT_ATTRS, read_attr


class Event(NamedTuple):
    t_ns: int
    kind: str
    detail: str


@dataclasses.dataclass(frozen=True)
class FrameSamples:
    """Pose and force at every video frame's time: the model's (S, P, F) samples.

    ``valid`` is False where the frame time lies outside the pose or force samples'
    range (the end value is held there) or in a gap longer than ``max_gap_s``.
    """

    index: np.ndarray  # (N,) frame index into /video/frames
    t_ns: np.ndarray  # (N,) frame time, ns since the recording started
    quat: np.ndarray  # (N, 4) w,x,y,z, unit, w >= 0
    wrench: np.ndarray  # (N, 6) Fx,Fy,Fz N; Tx,Ty,Tz N*m
    pose_valid: np.ndarray  # (N,) bool
    force_valid: np.ndarray  # (N,) bool

    @property
    def valid(self) -> np.ndarray:
        return self.pose_valid & self.force_valid

    def __len__(self) -> int:
        return len(self.index)


def _read(path: Path, ds: h5py.Dataset, selection: Any = ()) -> np.ndarray:
    try:
        return ds[selection]
    except OSError as exc:
        first = str(exc).strip().splitlines()[0] if str(exc).strip() else type(exc).__name__
        hint = " (its compression filter is not available here: update hdf5plugin)" if "filter" in first.lower() else ""
        raise RecordingError(f"{path}: cannot read {ds.name} ({first}){hint}: the file may be damaged") from None


class Stream:
    """One stream: its sample dataset (lazy) and its times (loaded on first use)."""

    def __init__(self, path: Path, group: h5py.Group, name: str):
        self.name = name
        self._path = path
        self._group = group
        self.attrs = {k: read_attr(v) for k, v in group.attrs.items()}
        data_name = self.attrs.get("data_name") or KNOWN_STREAMS.get(name, {}).get("data_name", "data")
        if data_name not in group or "t_ns" not in group:
            missing = data_name if data_name not in group else "t_ns"
            raise RecordingError(f"{path}: stream '{name}' is damaged: it has no '{missing}' dataset")
        self.data: h5py.Dataset = group[data_name]
        self.data_name = data_name
        known = KNOWN_STREAMS.get(name)
        if known is not None:
            want = ("N", "H", "W", 3) if name == "video" else ("N",) + tuple(known["shape"])
            got = self.data.shape
            fits = len(got) == len(want) and all(w in ("N", "H", "W") or g == w for g, w in zip(got, want))
            if not fits or self.data.dtype != np.dtype(known["dtype"]):
                raise RecordingError(
                    f"{path}: stream '{name}' is damaged: {data_name} is {self.data.dtype} {got}, "
                    f"expected {known['dtype']} ({', '.join(map(str, want))})"
                )
        lengths = [group[k].shape[0] for k in (data_name, "t_ns", "recv_ns", "device_t", "seq") if k in group]
        self.n = int(min(lengths))

    def __len__(self) -> int:
        return self.n

    @property
    def nominal_rate_hz(self) -> float:
        return float(self.attrs.get("nominal_rate_hz", 0.0) or 0.0)

    @property
    def optional(self) -> list[str]:
        """Which of the optional per-sample fields this stream has."""
        return [k for k in ("recv_ns", "device_t", "seq") if k in self._group]

    def _column(self, key: str) -> np.ndarray | None:
        if key not in self._group:
            return None
        return _read(self._path, self._group[key], slice(0, self.n))

    @functools.cached_property
    def t_ns(self) -> np.ndarray:
        return self._column("t_ns")

    @functools.cached_property
    def recv_ns(self) -> np.ndarray | None:
        return self._column("recv_ns")

    @functools.cached_property
    def device_t(self) -> np.ndarray | None:
        return self._column("device_t")

    @functools.cached_property
    def seq(self) -> np.ndarray | None:
        return self._column("seq")

    def values(self) -> np.ndarray:
        """All samples as an array (for pose and force; video is better read by index)."""
        return _read(self._path, self.data, slice(0, self.n))


class Recording:
    """An open recording. Use :meth:`open`; close it (or use ``with``) when done."""

    def __init__(self, path: Path, f: h5py.File, live: bool):
        self.path = path
        self._f = f
        self.live = live  # opened in SWMR-read mode: still being written, or left by a crash
        self.attrs = {k: read_attr(v) for k, v in f.attrs.items()}
        listed = self.attrs["streams"]
        self.streams: list[str] = [listed] if isinstance(listed, str) else [str(s) for s in listed]
        self._reset_caches()

    @classmethod
    def open(cls, path) -> "Recording":
        path = Path(path)
        f, live = open_h5(path)
        try:
            _check(path, f)
            rec = cls(path, f, live)
            for name in rec.streams:
                rec.stream(name)
        except BaseException:
            f.close()
            raise
        return rec

    def close(self) -> None:
        self._f.close()

    def __enter__(self) -> "Recording":
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def _reset_caches(self) -> None:
        self._streams: dict[str, Stream] = {}
        self._prepared: dict[str, tuple[np.ndarray, np.ndarray]] = {}
        self.__dict__.pop("events", None)

    def refresh(self) -> None:
        """See what a SWMR writer flushed since opening (no-op for closed files)."""
        if not self.live:
            return
        self._f.visititems(lambda _, obj: obj.refresh() if isinstance(obj, h5py.Dataset) else None)
        self._reset_caches()

    # -- metadata ------------------------------------------------------------------
    session_id = property(lambda self: self.attrs["session_id"])
    subject = property(lambda self: self.attrs["subject"])
    operator = property(lambda self: self.attrs.get("operator", ""))
    notes = property(lambda self: self.attrs.get("notes", ""))
    created_utc = property(lambda self: self.attrs["created_utc"])
    format_version = property(lambda self: int(self.attrs["format_version"]))
    t0_monotonic_ns = property(lambda self: int(self.attrs["t0_monotonic_ns"]))
    t0_utc_ns = property(lambda self: int(self.attrs["t0_utc_ns"]))

    def utc_ns(self, t_ns):
        """UTC (ns since the Unix epoch) of recording time(s) ``t_ns``."""
        return self.t0_utc_ns + np.asarray(t_ns, dtype=np.int64)

    @property
    def simulated(self) -> bool:
        """True if the file holds a simulator's ground truth (/sim)."""
        return "sim" in self._f

    @property
    def complete(self) -> bool:
        """True if the writer closed the file (False after a crash or while recording)."""
        return any(e.kind == "closed" for e in self.events)

    # -- streams -------------------------------------------------------------------
    def stream(self, name: str) -> Stream:
        if name not in self._streams:
            if name not in self.streams:
                have = ", ".join(self.streams) or "none"
                raise RecordingError(f"{self.path}: has no '{name}' stream (it has: {have})")
            if name not in self._f or not isinstance(self._f[name], h5py.Group):
                raise RecordingError(f"{self.path}: stream '{name}' is missing (the file lists it but has no /{name} group): the file is damaged")
            self._streams[name] = Stream(self.path, self._f[name], name)
        return self._streams[name]

    @property
    def n_frames(self) -> int:
        return self.stream("video").n if "video" in self.streams else 0

    @property
    def frame_shape(self) -> tuple[int, int] | None:
        return tuple(self.stream("video").data.shape[1:3]) if "video" in self.streams else None

    def frame(self, i: int) -> np.ndarray:
        """Frame ``i`` as (H, W, 3) uint8 RGB."""
        n = self.n_frames
        if not -n <= i < n:
            raise IndexError(f"frame {i} out of range: {self.path} has {n} frames")
        return _read(self.path, self.stream("video").data, i % n)

    def frames(self, indices) -> np.ndarray:
        """Frames at ``indices`` (any order, repeats allowed) as (k, H, W, 3)."""
        idx = np.asarray(indices, dtype=np.int64).reshape(-1)
        n = self.n_frames
        if idx.size and (idx.min() < -n or idx.max() >= n):
            raise IndexError(f"frame indices out of range: {self.path} has {n} frames")
        unique, inverse = np.unique(idx % max(n, 1), return_inverse=True)
        if unique.size == 0:
            return np.zeros((0,) + self.stream("video").data.shape[1:], dtype=np.uint8)
        data = self.stream("video").data
        # h5py's fancy (list) indexing is ~30x slower than reading runs of consecutive
        # frames as slices: read each run of consecutive indices with one slice.
        out = np.empty((unique.size,) + data.shape[1:], dtype=data.dtype)
        breaks = np.flatnonzero(np.diff(unique) != 1) + 1
        for run in np.split(np.arange(unique.size), breaks):
            lo, hi = int(unique[run[0]]), int(unique[run[-1]]) + 1
            out[run[0]: run[-1] + 1] = _read(self.path, data, slice(lo, hi))
        return out[inverse.reshape(-1)]

    def _samples(self, name: str) -> tuple[np.ndarray, np.ndarray]:
        """Sorted, cleaned (t, values) of the pose or force stream, cached."""
        if name not in self._prepared:
            s = self.stream(name)
            t, values = interp.prepare(s.t_ns, s.values(), quaternion=(name == "imu"))
            if len(t) == 0:
                raise RecordingError(f"{self.path}: stream '{name}' has no usable samples")
            self._prepared[name] = (t, values)
        return self._prepared[name]

    def pose_at(self, t_ns) -> np.ndarray:
        """Probe orientation (k, 4) w,x,y,z at recording time(s) ``t_ns`` (slerp, w >= 0)."""
        t, q = self._samples("imu")
        return interp.slerp_prepared(interp.bracket(t_ns, t), q)

    def force_at(self, t_ns) -> np.ndarray:
        """Wrench (k, 6) at recording time(s) ``t_ns`` (linear interpolation)."""
        t, w = self._samples("ft")
        return interp.lerp_prepared(interp.bracket(t_ns, t), w)

    def frame_samples(self, *, max_gap_s: float | None = 0.1, lags_ns: Mapping[str, int] | None = None) -> FrameSamples:
        """Pose and force at each video frame's time.

        A recording without a pose (force) stream gives NaN there, with
        ``pose_valid`` (``force_valid``) False for every frame.

        ``max_gap_s``: a frame whose two neighbouring pose (force) samples are further
        apart than this is not valid (an IMU unplugged for a second has no pose to
        give); None accepts any gap. ``lags_ns``: per stream, how late its timestamps
        are against the truth (from temporal calibration); subtracted before sampling.
        """
        lags = dict(lags_ns or {})
        t_frames = self.stream("video").t_ns
        true_t = t_frames - int(lags.get("video", 0))
        gap = None if max_gap_s is None else int(round(max_gap_s * 1e9))
        out = {}
        for name in ("imu", "ft"):
            if name not in self.streams:  # a video-only recording (e.g. a DICOM cine): nothing to sample
                width = 4 if name == "imu" else 6
                out[name] = (np.full((len(t_frames), width), np.nan), np.zeros(len(t_frames), dtype=bool))
                continue
            t, values = self._samples(name)
            b = interp.bracket(true_t + int(lags.get(name, 0)), t)
            ok = b.inside if gap is None else b.inside & (b.span_ns <= gap)
            value = interp.slerp_prepared(b, values) if name == "imu" else interp.lerp_prepared(b, values)
            out[name] = (value, ok)
        return FrameSamples(
            index=np.arange(len(t_frames), dtype=np.int64),
            t_ns=t_frames,
            quat=out["imu"][0],
            wrench=out["ft"][0],
            pose_valid=out["imu"][1],
            force_valid=out["ft"][1],
        )

    # -- events, counters, truth ---------------------------------------------------
    @functools.cached_property
    def events(self) -> list[Event]:
        if "events" not in self._f:
            return []
        rows = _read(self.path, self._f["events"])
        return [Event(int(r["t_ns"]), r["kind"].decode("utf-8", "replace"), r["detail"].decode("utf-8", "replace")) for r in rows]

    @property
    def counters(self) -> dict[str, dict[str, int]]:
        out = {}
        for name in self.streams:
            group = self._f[name]
            if "counters" in group:
                names = read_attr(group["counters"].attrs.get("names", []))
                values = _read(self.path, group["counters"])
                out[name] = {str(k): int(v) for k, v in zip(names, values)}
        return out

    def sim_truth(self) -> dict | None:
        """The simulator's ground truth under /sim, or None for a real recording.

        ``{"attrs": {...}, "<stream>": {"true_t_ns": array, ...}}``; arrays are cut to
        their stream's length (frame truth to the number of frames).
        """
        if "sim" not in self._f:
            return None
        group = self._f["sim"]
        out: dict[str, Any] = {"attrs": {}}
        for key, value in group.attrs.items():
            text = read_attr(value)
            try:
                out["attrs"][key] = json.loads(text) if isinstance(text, str) else text
            except json.JSONDecodeError:
                out["attrs"][key] = text
        for name, sub in group.items():
            if not isinstance(sub, h5py.Group):
                continue
            n = self.stream(name).n if name in self.streams else None
            out[name] = {key: _read(self.path, ds, slice(0, n)) for key, ds in sub.items() if isinstance(ds, h5py.Dataset)}
        return out


def _check(path: Path, f: h5py.File) -> None:
    """RecordingError unless ``f`` is a usdemo recording this version reads."""
    fmt = read_attr(f.attrs.get("format", ""))
    if fmt != FORMAT:
        what = f"its format attribute is {fmt!r}" if fmt else "it has no format attribute"
        raise RecordingError(f"{path}: an HDF5 file but not a usdemo recording ({what}, expected {FORMAT!r})")
    version = read_attr(f.attrs.get("format_version"))
    if isinstance(version, bool) or not isinstance(version, (int, np.integer)) or version < 1:
        raise RecordingError(f"{path}: a usdemo recording with an invalid format_version ({version!r}): the file is damaged")
    if version > FORMAT_VERSION:
        raise RecordingError(
            f"{path}: written in recording format version {version}, newer than this usdemo reads "
            f"(up to {FORMAT_VERSION}): upgrade usdemo"
        )
    missing = [a for a in REQUIRED_ROOT_ATTRS if a not in f.attrs]
    if missing:
        raise RecordingError(f"{path}: a usdemo recording missing root attribute(s) {', '.join(missing)}: the file is damaged")
