"""What every exporter shares: a new output file that never overwrites, and the
per-frame pose and force of a recording (absent streams give invalid samples)."""

from __future__ import annotations

import contextlib
import uuid
from pathlib import Path

import numpy as np

from usdemo.recording import _publish


@contextlib.contextmanager
def new_file(path):
    """Yield a temporary path beside ``path``; publish it there on success, never overwriting.

    The name is checked first and taken with a hard link at the end (RecordingError if
    something took it meanwhile); on any error or stop nothing is left behind.
    """
    path = Path(path)
    _publish.check_new_path(path)
    tmp = _publish.temporary_name(path, uuid.uuid4().hex)
    try:
        yield tmp
    except BaseException:
        _publish.discard(tmp)
        raise
    _publish.publish(tmp, path)


def frame_pose_force(rec):
    """(t_ns, quat (N,4), wrench (N,6), pose_valid, force_valid) at every frame of ``rec``."""
    fs = rec.frame_samples()
    return (np.asarray(fs.t_ns, dtype=np.int64), np.asarray(fs.quat, dtype=np.float64),
            np.asarray(fs.wrench, dtype=np.float64), np.asarray(fs.pose_valid, bool), np.asarray(fs.force_valid, bool))


def frame_blocks(rec, n: int, block: int = 32):
    """(start, frames) in blocks of consecutive frames, so a long video is never all in memory."""
    for start in range(0, n, block):
        yield start, rec.frames(np.arange(start, min(n, start + block)))
