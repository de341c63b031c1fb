"""Frames for training: lazy HDF5 reading that survives DataLoader workers, a cache, augmentation.

h5py handles must not cross a ``fork`` or be pickled (a handle opened in the parent and
used in a worker corrupts reads). :class:`FrameStore` therefore opens each recording
lazily in whichever process reads, remembers the process id it opened in, and drops
its handles from the pickled state. Pixels are resized once to the model's input and
kept as uint8: a cached 64x64 frame costs 12 KiB, a 224x224 one 147 KiB.
"""

from __future__ import annotations

import contextlib
import os

import cv2
import numpy as np
import torch
from torch.nn import functional as nnf

from usdemo.errors import RecordingError
from usdemo.model.data import LabelledFrames


def resize_frames(frames: np.ndarray, size: int) -> np.ndarray:
    """(k,H,W,3) uint8 RGB -> (k,3,size,size) uint8. The whole field of view is kept
    (stretched, not cropped): image quality depends on what is at the sector's edges too."""
    out = np.empty((len(frames), 3, size, size), dtype=np.uint8)
    for i, frame in enumerate(frames):
        out[i] = resize_frame(frame, size).transpose(2, 0, 1)
    return out


def resize_frame(frame: np.ndarray, size: int) -> np.ndarray:
    """One (H,W,3) uint8 RGB frame -> (size,size,3), as :func:`resize_frames` resizes it (unchanged when
    already that size): what the live guidance process is sent, so it receives kilobytes, not a full frame."""
    if frame.shape[0] != size or frame.shape[1] != size:
        frame = cv2.resize(frame, (size, size), interpolation=cv2.INTER_AREA)
    return frame


def read_sorted_frames(rec, indices: np.ndarray) -> np.ndarray:
    """Frames at increasing ``indices``, read as runs of consecutive frames.

    h5py's fancy indexing (``dataset[[3, 8, 19]]``) is ~30x slower than reading the
    same frames one slice at a time (0.77 s against 0.025 s for 20 frames of 320x240),
    so a batch is read run by run.
    """
    if len(indices) == 0:
        return np.asarray(rec.frames(indices))
    data = rec.stream("video").data
    runs = np.split(indices, np.flatnonzero(np.diff(indices) != 1) + 1)
    try:
        return np.concatenate([data[int(r[0]) : int(r[-1]) + 1] for r in runs])
    except OSError as exc:
        raise RecordingError(f"{rec.path}: cannot read video frames ({str(exc).strip() or type(exc).__name__}): "
                             "the file may be damaged") from None


class FrameStore:
    """Reads frames of a list of recordings, resized to ``size``, opening files lazily per process."""

    def __init__(self, paths: list[str], size: int, opener=None):
        self.paths = list(paths)
        self.size = int(size)
        self._opener = opener
        self._stack: contextlib.ExitStack | None = None
        self._handles: dict[int, object] = {}
        self._pid = os.getpid()

    def __getstate__(self):
        state = self.__dict__.copy()
        state["_stack"], state["_handles"] = None, {}
        return state

    def _recording(self, source: int):
        if self._pid != os.getpid():
            # Forked: the parent's handles are not ours to use (nor to close).
            self._stack, self._handles, self._pid = None, {}, os.getpid()
        rec = self._handles.get(source)
        if rec is None:
            opener = self._opener
            if opener is None:
                from usdemo.recording import Recording

                opener = Recording.open
            if self._stack is None:
                self._stack = contextlib.ExitStack()
            rec = self._stack.enter_context(opener(self.paths[source]))
            self._handles[source] = rec
        return rec

    def read(self, source: int, frame_indices) -> np.ndarray:
        """Frames ``frame_indices`` of recording ``source`` as (k,3,size,size) uint8, in the order asked."""
        idx = np.asarray(frame_indices, dtype=np.int64)
        order = np.argsort(idx, kind="stable")
        unique, inverse = np.unique(idx[order], return_inverse=True)
        pixels = resize_frames(read_sorted_frames(self._recording(source), unique), self.size)
        out = np.empty((len(idx), 3, self.size, self.size), dtype=np.uint8)
        out[order] = pixels[inverse]
        return out

    def close(self) -> None:
        if self._stack is not None and self._pid == os.getpid():
            self._stack.close()
        self._stack, self._handles = None, {}


def preload(frames: LabelledFrames, store: FrameStore, chunk: int = 256):
    """Read every sample's pixels into one (N,3,s,s) uint8 array, in file order.

    A generator: yields (done, total) after each chunk and returns the array.
    """
    n = len(frames)
    cache = np.empty((n, 3, store.size, store.size), dtype=np.uint8)
    done = 0
    for source in np.unique(frames.source):
        rows = np.flatnonzero(frames.source == source)
        rows = rows[np.argsort(frames.frame[rows], kind="stable")]  # sequential reads
        for start in range(0, len(rows), chunk):
            part = rows[start : start + chunk]
            cache[part] = store.read(int(source), frames.frame[part])
            done += len(part)
            yield done, n
    store.close()
    return cache


def cache_bytes(n_samples: int, size: int) -> int:
    return int(n_samples) * 3 * int(size) * int(size)


class QualityDataset(torch.utils.data.Dataset):
    """Samples ``rows`` of a :class:`LabelledFrames`; a whole batch is fetched at once.

    Items are ``(S uint8 (3,s,s), P (4,), F (6,), y, row)``; batches come pre-collated
    from :meth:`__getitems__`, so pass ``collate_fn=already_collated`` to the DataLoader.
    """

    def __init__(self, frames: LabelledFrames, rows, store: FrameStore, cache: np.ndarray | None = None):
        self.frames = frames
        self.rows = np.asarray(rows, dtype=np.int64)
        self.store = store
        self.cache = cache

    def __len__(self) -> int:
        return len(self.rows)

    def _pixels(self, rows: np.ndarray) -> np.ndarray:
        if self.cache is not None:
            return self.cache[rows]
        out = np.empty((len(rows), 3, self.store.size, self.store.size), dtype=np.uint8)
        sources = self.frames.source[rows]
        for source in np.unique(sources):
            where = np.flatnonzero(sources == source)
            out[where] = self.store.read(int(source), self.frames.frame[rows[where]])
        return out

    def __getitems__(self, indices):
        rows = self.rows[np.asarray(indices, dtype=np.int64)]
        f = self.frames
        return (
            torch.from_numpy(self._pixels(rows)),
            torch.from_numpy(f.pose[rows]),
            torch.from_numpy(f.wrench[rows]),
            torch.from_numpy(f.label[rows]),
            torch.from_numpy(rows),
        )

    def __getitem__(self, i):
        s, p, w, y, r = self.__getitems__([i])
        return s[0], p[0], w[0], y[0], r[0]


def already_collated(batch):
    return batch


def to_unit_float(images: torch.Tensor) -> torch.Tensor:
    return images.float().div_(255.0)


def augment_batch(
    images: torch.Tensor,
    generator: torch.Generator,
    gain: float = 0.15,
    gamma: float = 0.15,
    shift: float = 0.04,
) -> torch.Tensor:
    """Light, ultrasound-plausible jitter of a float [0,1] batch (B,3,H,W).

    - gain: x * U(1-gain, 1+gain), the scanner's overall gain knob;
    - gamma: x ** exp(U(-gamma, gamma)), a change of dynamic range / compression curve;
    - shift: a translation of up to ``shift`` of the size, zero-filled (outside the
      sector the image is black anyway): the anatomy drifts a little in the frame.
    No flips and no rotations: a lateral flip mirrors the anatomy while the probe's
    pose and torques stay as measured, so the (S, P, F) sample would describe a scan
    that never happened; a vertical flip puts the far field at the skin line.
    """
    b, _, h, w = images.shape
    draws = torch.rand((b, 4), generator=generator).to(images.device) * 2.0 - 1.0
    g = (1.0 + gain * draws[:, 0]).view(b, 1, 1, 1)
    e = torch.exp(gamma * draws[:, 1]).view(b, 1, 1, 1)
    images = (images.clamp(0.0, 1.0) * g).clamp_(0.0, 1.0).pow(e)
    # Whole-pixel shifts sampled exactly (nearest): no blur from resampling.
    dx = torch.round(draws[:, 2] * shift * w) * (2.0 / w)
    dy = torch.round(draws[:, 3] * shift * h) * (2.0 / h)
    theta = torch.zeros((b, 2, 3), device=images.device, dtype=images.dtype)
    theta[:, 0, 0] = 1.0
    theta[:, 1, 1] = 1.0
    theta[:, 0, 2] = dx.to(images.dtype)
    theta[:, 1, 2] = dy.to(images.dtype)
    grid = nnf.affine_grid(theta, list(images.shape), align_corners=False)
    return nnf.grid_sample(images, grid, mode="nearest", padding_mode="zeros", align_corners=False)
