"""Per-frame CSV for spreadsheet and R users: time, pose, force, labels.

``OUT_DIR/frames.csv`` has one row per video frame: ``frame``, ``t_s`` (recording
clock), ``utc`` (ISO 8601), the probe orientation ``qw qx qy qz`` and the wrench
``fx fy fz`` (N) ``tx ty tz`` (N*m) at the frame time (interpolated; empty where no
sample lies near), ``merged`` (1 good, 0 unacceptable, -1 undecided, empty without a
merge) and one column ``label_<annotator>`` per annotator (empty where unlabelled).
``OUT_DIR/events.csv`` lists the recording's events. The folder must be new.
"""

from __future__ import annotations

import csv
import datetime
import os
import warnings
from pathlib import Path

import numpy as np

from usdemo.interop._output import frame_pose_force
from usdemo.interop.ros_messages import InteropError
from usdemo.jobs import Job, Progress, should_stop

POSE = ("qw", "qx", "qy", "qz")
FORCE = ("fx", "fy", "fz", "tx", "ty", "tz")


def recording_labels(path, study=None) -> tuple[np.ndarray | None, list[str], np.ndarray]:
    """(merged labels or None, annotator names, (n_frames, n_annotators) labels, -1 absent)."""
    from usdemo.annotate import LabelError, LabelStore, RecordingRef, StaleLabelsWarning, load_merged_labels

    if study is not None and not Path(study).is_dir():
        # A folder the user named that is not there would silently give no labels at all.
        raise InteropError(f"--study {study}: no such folder: give the study folder that holds the labels")
    ref = RecordingRef.from_recording(path)
    store = LabelStore.for_recording(path, study)
    names, matrix = store.matrix(ref)
    try:
        with warnings.catch_warnings():
            # A merge older than the labels is still the merge; the export says which it is.
            warnings.simplefilter("ignore", StaleLabelsWarning)
            merged = load_merged_labels(path, study, on_stale="ignore")
    except LabelError:
        merged = None
    return merged, names, matrix


def _utc(t0_utc_ns: int, t_ns: int) -> str:
    ns = t0_utc_ns + int(t_ns)
    stamp = datetime.datetime.fromtimestamp(ns // 1_000_000_000, datetime.timezone.utc)
    return stamp.strftime("%Y-%m-%dT%H:%M:%S") + f".{ns % 1_000_000_000:09d}Z"


def _cell(value: float, ok: bool) -> str:
    return f"{value:.9g}" if ok else ""


def export_csv(recording, out_dir, *, study=None, stop=None) -> Job[Path]:
    """Job: write ``out_dir/frames.csv`` and ``out_dir/events.csv`` for ``recording``."""
    from usdemo.recording import Recording

    out_dir = Path(out_dir)
    if out_dir.exists():
        raise InteropError(f"{out_dir}: already exists; the CSV export writes a new folder: choose a new name")
    merged, names, matrix = recording_labels(recording, study)
    with Recording.open(recording) as rec:
        t_ns, quat, wrench, pose_ok, force_ok = frame_pose_force(rec)
        events = rec.events
        t0 = rec.t0_utc_ns
    tmp = out_dir.with_name(f".{out_dir.name}.part")
    if tmp.exists():
        raise InteropError(f"{tmp}: left by an interrupted export; delete it and export again")
    if not out_dir.parent.is_dir():
        raise InteropError(f"{out_dir}: folder {out_dir.parent} does not exist; create it first")
    tmp.mkdir()
    try:
        header = ["frame", "t_s", "utc", *POSE, *FORCE, "pose_valid", "force_valid", "merged"] + [f"label_{n}" for n in names]
        n = len(t_ns)
        with open(tmp / "frames.csv", "w", newline="", encoding="utf-8") as fh:
            w = csv.writer(fh)
            w.writerow(header)
            for i in range(n):
                row = [i, f"{t_ns[i] * 1e-9:.9f}", _utc(t0, t_ns[i])]
                row += [_cell(v, pose_ok[i]) for v in quat[i]] + [_cell(v, force_ok[i]) for v in wrench[i]]
                row += [int(pose_ok[i]), int(force_ok[i]), "" if merged is None else int(merged[i])]
                row += ["" if v < 0 else int(v) for v in matrix[i]]
                w.writerow(row)
                if (i + 1) % 2000 == 0 or i + 1 == n:
                    yield Progress("step", stage="frames", step=i + 1, steps=n)
                    if should_stop(stop):
                        raise _Stopped()
        with open(tmp / "events.csv", "w", newline="", encoding="utf-8") as fh:
            w = csv.writer(fh)
            w.writerow(["t_s", "kind", "detail"])
            for e in events:
                w.writerow([f"{e.t_ns * 1e-9:.9f}", e.kind, e.detail])
        os.rename(tmp, out_dir)  # the folder appears whole or not at all
    except _Stopped:
        _remove(tmp)
        yield Progress("stopped", message=f"export stopped; {out_dir} was not written")
        return None
    except BaseException:
        _remove(tmp)
        raise
    what = f"merged labels and {len(names)} annotators" if merged is not None else f"{len(names)} annotators, no merge"
    message = f"wrote {out_dir}/frames.csv ({n} frames; {what}) and events.csv ({len(events)} events)"
    yield Progress("done", message=message, result=out_dir)
    return out_dir


class _Stopped(Exception):
    pass


def _remove(folder: Path) -> None:
    for p in folder.glob("*"):
        p.unlink()
    folder.rmdir()
