"""Decoded frames for the Annotate tab: an LRU cache filled ahead of the cursor by a worker.

A step must show its frame within a screen refresh, and decoding a 1920x1080 frame
(HDF5 read plus decompression) takes several milliseconds, so the GUI thread never
decodes: it takes frames out of the cache, and a worker thread keeps the cache filled
ahead of the cursor in the direction it moves (and a little behind it, for stepping
back). The worker has the decoding done by a helper process
(:mod:`usdemo.recording.decoder`: h5py holds the GIL while it decodes), and decodes
itself only while that process starts or if it cannot. With ``decoder="chunks"`` there
is no process: frames are read as raw chunks and decompressed by a few threads at once
(:class:`usdemo.recording.chunks.FrameDecoder`; lz4 releases the GIL), a batch of the
frames ahead at a time, and the cache keeps each decompressed buffer itself, no copy
into a slot. It also reads the windows of
force and pose samples the plots show, so once a recording is open the GUI thread does
not touch the file.

No Qt here: the worker announces results through plain callbacks, called in the
worker thread; the tab turns them into queued Qt signals.

A frame the cursor landed on that was not cached (a jump) is decoded first and alone;
then, with ``prefetch_after_shown``, the worker waits (at most ``shown_wait_s``) until
the caller says with :meth:`shown` that it is on screen before decoding ahead: on two
cores, decoding the next frames while the GUI thread paints this one slowed that paint
by several milliseconds (measured with one other CPU-bound process running).
"""

from __future__ import annotations

import collections
import contextlib
import threading
from dataclasses import dataclass

import numpy as np

from usdemo.errors import UsdemoError
from usdemo.recording.chunks import FrameDecoder, default_threads
from usdemo.recording.decoder import DecoderProcess, make_pool, read_frame_into
# The plot windows live below both this cache and the decoder process, which reads them too.
from usdemo.recording.signal_window import (  # noqa: F401  (SignalWindow: the Annotate tab's plots import it from here)
    READ_ERRORS, SignalWindow, WindowReader)

DEFAULT_BUDGET_BYTES = 256 * 1024 * 1024
DECODERS = ("process", "h5py-process", "thread", "chunks")
MAX_AHEAD, MAX_BEHIND = 64, 16
SHOWN_WAIT_S = 0.05  # the longest the prefetch waits for a jumped-to frame to be painted


@dataclass
class CacheStats:
    hits: int = 0
    misses: int = 0
    decoded: int = 0
    decoded_in_process: int = 0  # by the helper process (the rest by the worker thread)


class FrameCache:
    """Frames of one open recording, decoded ahead of the cursor.

    ``on_frame(index)`` is called (in the worker) when the frame the cursor is on
    enters the cache, ``on_window(window)`` when a window asked for with
    :meth:`request_window` is read, ``on_error(message)`` for what cannot be read.
    ``decoder`` is ``"h5py-process"`` (the default: a helper process reading through
    h5py, one RGB frame at a time; the worker thread meanwhile), ``"process"`` (the
    helper process reading raw chunks and decoding a batch at a time in parallel
    threads, into slots of Qt's RGB32 layout: measured slower at 1080p on the loaded
    development machine, see docs/performance.md, so not the default), ``"thread"``
    (the worker thread only, through h5py) or ``"chunks"`` (raw chunks decoded by
    threads of this process, no helper). The cache owns the recording and closes it.
    """

    def __init__(self, recording, budget_bytes: int = DEFAULT_BUDGET_BYTES, on_frame=None, on_window=None, on_error=None,
                 decoder: str = "h5py-process", prefetch_after_shown: bool = False, shown_wait_s: float = SHOWN_WAIT_S):
        if decoder not in DECODERS:
            raise ValueError(f"decoder must be one of {', '.join(DECODERS)}, not {decoder!r}")
        self._rec = recording
        self.n_frames = int(recording.n_frames)
        h, w = recording.frame_shape
        self.frame_bytes = int(h) * int(w) * (4 if decoder in ("process", "chunks") else 3)  # B,G,R,255 or RGB
        self.capacity = min(max(8, int(budget_bytes) // max(self.frame_bytes, 1)), max(self.n_frames, 1))
        # Leave room in the cache for frames the user stepped over recently.
        self.ahead = max(1, min(MAX_AHEAD, self.capacity * 2 // 3))
        self.behind = max(1, min(MAX_BEHIND, self.capacity // 6))
        self.on_frame, self.on_window, self.on_error = on_frame, on_window, on_error
        self.stats = CacheStats()
        self._chunks: FrameDecoder | None = None
        if decoder == "chunks":
            # frames kept in the byte order Qt paints without converting (see FrameDecoder)
            self._chunks = FrameDecoder(recording, bgrx=True)
            self._pool, self._shm = [None] * self.capacity, None  # slots hold the decoders' own buffers
        else:
            channels = 4 if decoder == "process" else 3  # B,G,R,255: painted without a conversion
            self._pool, self._shm = make_pool(self.capacity, (h, w), shared=decoder.endswith("process"), channels=channels)
        # a batch is as many frames as threads: a jump waits for at most one batch before its frame
        self._batch = default_threads() if decoder in ("process", "chunks") else 1
        self._process = None
        if self._shm is not None:
            try:
                self._process = DecoderProcess(str(recording.path), self._shm, self._pool.shape,
                                               h5py=decoder == "h5py-process")
            except OSError:
                self._process = None  # no process: the worker thread decodes, as before it starts
        self._windows = WindowReader(recording)
        self._slot_of: collections.OrderedDict[int, int] = collections.OrderedDict()  # LRU, most recent last
        self._free = list(range(self.capacity))
        self._failed: set[int] = set()
        self._cond = threading.Condition()
        self._target = (0, 1)
        self._generation = 0
        self._planned = -1
        self._window: tuple[float, float] | None = None
        self._protected: frozenset[int] = frozenset()
        self._pinned: int | None = None
        self._prefetch_after_shown = bool(prefetch_after_shown)
        self._shown_wait_s = float(shown_wait_s)
        self._shown: int | None = None
        self._stopping = False
        self._thread = threading.Thread(target=self._run, name="usdemo-frame-cache", daemon=True)
        self._thread.start()

    @property
    def decoder(self) -> str:
        """Who decodes now: ``chunks``, ``process`` once the helper runs, else ``thread``."""
        if self._chunks is not None:
            return "chunks"
        return "process" if self._process is not None and self._process.ready else "thread"

    # -- the GUI side --------------------------------------------------------------------
    def get(self, index: int) -> np.ndarray | None:
        """The decoded frame (H, W, 3 RGB) if cached (never decodes), else None.

        The frame returned is kept until another one is taken: it is the one on screen.
        """
        frame = self.get_for_display(index)
        if frame is not None and frame.shape[-1] == 4:
            return frame[..., 2::-1]  # the RGB view of B, G, R, X: no copy
        return frame

    def get_for_display(self, index: int) -> np.ndarray | None:
        """Like :meth:`get`, in the layout the cache holds: (H, W, 3) RGB, or with the
        ``chunks`` decoder (H, W, 4) B, G, R, 255, which is Qt's ``QImage.Format_RGB32``."""
        with self._cond:
            slot = self._slot_of.get(index)
            if slot is None:
                self.stats.misses += 1
                return None
            self._slot_of.move_to_end(index)
            self._pinned = index
            self.stats.hits += 1
            frame = self._pool[slot]
        frame.flags.writeable = False
        return frame

    def has(self, index: int) -> bool:
        with self._cond:
            return index in self._slot_of

    def failed(self, index: int) -> bool:
        with self._cond:
            return index in self._failed

    def request(self, index: int, direction: int = 1) -> None:
        """The cursor is at ``index`` moving in ``direction`` (+1 or -1): decode around it."""
        index = min(max(int(index), 0), self.n_frames - 1)
        direction = 1 if direction >= 0 else -1
        with self._cond:
            if self._target == (index, direction) and self._planned == self._generation:
                return
            self._target = (index, direction)
            self._generation += 1
            self._cond.notify_all()

    def shown(self, index: int) -> None:
        """Frame ``index`` is on screen (with ``prefetch_after_shown``, decoding ahead may go on)."""
        with self._cond:
            if self._shown != index:
                self._shown = int(index)
                self._cond.notify_all()

    def request_window(self, t0: float, t1: float) -> None:
        """Read the plotted streams between recording times ``t0`` and ``t1`` (s)."""
        with self._cond:
            self._window = (float(t0), float(t1))
            self._cond.notify_all()

    def wait_for(self, index: int, timeout: float = 5.0) -> bool:
        """Block until frame ``index`` is cached (for scripts and tests; never the GUI)."""
        with self._cond:
            return self._cond.wait_for(lambda: index in self._slot_of or index in self._failed or self._stopping, timeout) and index in self._slot_of

    def wait_for_process(self, timeout: float = 30.0) -> bool:
        """Block until the helper process decodes (for benchmarks and tests)."""
        with self._cond:
            return self._cond.wait_for(lambda: self.decoder == "process" or self._process is None or self._process.failed is not None, timeout) and self.decoder == "process"

    def close(self) -> None:
        with self._cond:
            if self._stopping:
                return
            self._stopping = True
            self._cond.notify_all()
        self._thread.join(timeout=10)
        if self._process is not None:
            self._process.close()
        if self._chunks is not None:
            self._chunks.close()
        self._slot_of.clear()
        self._pool = None
        if self._shm is not None:
            # The block goes once the last view of it (an image on screen) is gone.
            with contextlib.suppress(FileNotFoundError):
                self._shm.unlink()
            self._shm = None
        self._rec.close()

    # -- the worker ----------------------------------------------------------------------
    def _plan(self, index: int, direction: int) -> list[int]:
        """Frames to hold, most wanted first: the cursor, then ahead, then behind."""
        ahead = [index + direction * k for k in range(1, self.ahead + 1)]
        behind = [index - direction * k for k in range(1, self.behind + 1)]
        return [i for i in [index] + ahead + behind if 0 <= i < self.n_frames]

    def _run(self) -> None:
        while True:
            with self._cond:
                self._cond.wait_for(lambda: self._stopping or self._window is not None or self._planned != self._generation, timeout=0.2)
                if self._stopping:
                    return
                if self._window is None and self._planned == self._generation:
                    self._check_process()
                    continue
                generation = self._generation
                index, direction = self._target
                window, self._window = self._window, None
                plan = self._plan(index, direction)
                self._protected = frozenset(plan)
                # Touch what is already there, least wanted first, so that eviction
                # takes frames outside the plan before any inside it.
                for i in reversed(plan):
                    if i in self._slot_of:
                        self._slot_of.move_to_end(i)
                todo = [i for i in plan if i not in self._slot_of and i not in self._failed]
            if todo and todo[0] == index:
                self._decode(index)  # the frame on screen before anything else
                todo = todo[1:]
                if self._prefetch_after_shown:
                    with self._cond:  # let it be painted before decoding competes with that
                        self._cond.wait_for(lambda: self._shown == index or self._stopping
                                            or self._generation != generation, self._shown_wait_s)
            if window is not None:
                self._read_window(*window)
            batch = self._batch
            for k in range(0, len(todo), batch):
                with self._cond:
                    if self._stopping or self._generation != generation or self._window is not None:
                        break
                if self._chunks is not None:
                    self._decode_chunks(todo[k:k + batch])
                elif batch > 1 and self._process is not None and self._process.ready:
                    self._decode_in_process(todo[k:k + batch])
                else:
                    self._decode(todo[k])
            else:
                with self._cond:
                    if self._generation == generation:
                        self._planned = generation

    def _check_process(self) -> None:
        """(Lock held.) Notice when the helper process is ready, or failed to start."""
        if self._process is not None and not self._process.ready and self._process.failed is None:
            if self._process.poll_ready():
                self._cond.notify_all()
        if self._process is not None and self._process.failed is not None and not self._process.ready:
            self._cond.notify_all()

    def _take_slot(self) -> int:
        """(Lock held.) A free slot, evicting the least recently used unprotected frame."""
        if self._free:
            return self._free.pop()
        for victim in self._slot_of:
            if victim not in self._protected and victim != self._pinned:
                return self._slot_of.pop(victim)
        raise RuntimeError("frame cache: every slot is protected")  # capacity > plan + 1 by construction

    def _reserve(self, indices: list[int]) -> tuple[list[int], list[int]]:
        """The frames of ``indices`` not cached yet, each with a slot taken for it (as many
        as there are slots to take)."""
        with self._cond:
            indices = [i for i in indices if i not in self._slot_of]
            slots = []
            for _ in indices:
                try:
                    slots.append(self._take_slot())
                except RuntimeError:
                    break
            return indices[:len(slots)], slots

    def _decode_in_process(self, indices: list[int]) -> None:
        """Have the helper process decode several frames at once, in its threads."""
        indices, slots = self._reserve(indices)
        try:
            errors = self._process.decode_many(list(zip(indices, slots)))
        except ChildProcessError as exc:
            with self._cond:
                self._free.extend(slots)
            self._report(f"{exc}; decoding in this process from now on (slower steps)")
            return
        for index, slot, error in zip(indices, slots, errors):
            with self._cond:
                if error is not None:
                    self._free.append(slot)
                    self._failed.add(index)
                else:
                    self._slot_of[index] = slot
                    self.stats.decoded += 1
                    self.stats.decoded_in_process += 1
                self._cond.notify_all()
                wanted = index == self._target[0]
            if error is not None:
                self._report(error)
            elif wanted and self.on_frame is not None:
                self.on_frame(index)

    def _decode_chunks(self, indices: list[int]) -> None:
        """Decode several frames at once in the chunk decoder's threads."""
        indices, slots = self._reserve(indices)
        for (index, frame), slot in zip(self._chunks.decode(indices), slots):
            if isinstance(frame, BaseException):
                with self._cond:
                    self._free.append(slot)
                    self._failed.add(index)
                    self._cond.notify_all()
                self._report(f"frame {index} cannot be read ({frame})" if not isinstance(frame, UsdemoError) else str(frame))
                continue
            with self._cond:
                self._pool[slot] = frame
                self._slot_of[index] = slot
                self.stats.decoded += 1
                self._cond.notify_all()
                wanted = index == self._target[0]
            if wanted and self.on_frame is not None:
                self.on_frame(index)

    def _decode(self, index: int) -> None:
        if self._chunks is not None:
            self._decode_chunks([index])
            return
        with self._cond:
            if index in self._slot_of:
                return
            slot = self._take_slot()
            process = self._process
            if process is not None and not process.ready:
                self._check_process()
        try:
            if process is not None and process.ready:
                try:
                    process.decode(index, slot)
                    self.stats.decoded_in_process += 1
                except ChildProcessError as exc:
                    self._report(f"{exc}; decoding in this process from now on (slower steps)")
                    read_frame_into(self._rec, index, self._pool, slot)
            else:
                read_frame_into(self._rec, index, self._pool, slot)
        except READ_ERRORS as exc:
            with self._cond:
                self._free.append(slot)
                self._failed.add(index)
                self._cond.notify_all()
            self._report(f"frame {index} cannot be read ({exc})" if not isinstance(exc, UsdemoError) else str(exc))
            return
        with self._cond:
            self._slot_of[index] = slot
            self.stats.decoded += 1
            self._cond.notify_all()
            wanted = index == self._target[0]
        if wanted and self.on_frame is not None:
            self.on_frame(index)  # only the frame the cursor is on: the rest need no GUI wake-up

    def _read_window(self, t0: float, t1: float) -> None:
        process = self._process
        window = None
        if process is not None and process.ready:
            try:
                window, errors = process.read_window(t0, t1)
            except ChildProcessError:
                window = None
        if window is None:
            window, errors = self._windows.read(t0, t1)
        for message in errors:
            self._report(message)
        if self.on_window is not None:
            self.on_window(window)

    def _report(self, message: str) -> None:
        if self.on_error is not None:
            self.on_error(message)
