"""Decoding frames in a helper process, into shared memory (no Qt).

h5py holds the GIL while it reads and decompresses a frame (8 ms for 1920x1080 lz4), so a
decoding *thread* stalls the GUI thread whenever a key arrives mid-decode: measured on 2
cores, the p95 of a step at 1080p went from 13-21 ms with nothing decoding to 30-37 ms
with the prefetch thread at work. A process has a GIL of its own. It opens the recording
itself, decodes the frames it is asked for straight into a slot of a shared block, and
reads the plots' windows; the caller waits for the answer on a queue (releasing the GIL).

The process reads each frame's chunk directly and has a few threads decompress a batch at
once (:class:`usdemo.recording.chunks.FrameDecoder`; lz4 releases the GIL there), each
straight into its slot. Slots of 4 channels hold B, G, R, 255 bytes, Qt's RGB32 layout,
which the view paints without converting; the conversion runs in the decoding threads.
``h5py=True`` keeps the earlier design (h5py's own read, one frame at a time) for
comparison.

The pool of slots works without a process too (plain memory), which the frame cache
uses while the process starts, or if it cannot start.

The process runs at a lower priority (``DECODER_NICE``): most of what it does is decode
ahead, and on two cores shared with other work that must not take the core the GUI
thread paints on (bench/annotate.py, random jumps with one CPU-bound process beside).
While the GUI waits for a frame it is not running, so the process then has a core to
itself. It also keeps freed memory for the next frame instead of returning it to the
system (``MALLOC_MMAP_THRESHOLD_``, glibc): lz4 hands back each frame in a new buffer,
and faulting in a fresh 6 MB buffer per 1080p frame took longer than decompressing it.
"""

from __future__ import annotations

import os
import pickle
import queue
import signal
import struct
import subprocess
import sys
import threading
from multiprocessing import shared_memory
from pathlib import Path

import numpy as np

import usdemo
from usdemo.errors import UsdemoError

CALL_TIMEOUT_S = 30.0  # a decode takes milliseconds: this long means the process hangs
DECODER_NICE = 10  # below the GUI (see the module doc)
# glibc: buffers up to 64 MiB (a 4K RGB frame is 24 MiB) come from the heap and are reused
MALLOC_ENV = {"MALLOC_MMAP_THRESHOLD_": str(64 << 20), "MALLOC_TRIM_THRESHOLD_": str(256 << 20)}


class SharedFrames(np.ndarray):
    """Frames in a shared block; every view keeps the block mapped for as long as it lives
    (an image on screen may outlive the cache that decoded it)."""

    def __array_finalize__(self, obj) -> None:
        self._shm = getattr(obj, "_shm", None)


def make_pool(n_slots: int, frame_shape: tuple[int, int], shared: bool,
              channels: int = 3) -> tuple[np.ndarray, shared_memory.SharedMemory | None]:
    """(n_slots, H, W, channels) uint8 slots, in shared memory when ``shared`` and it has room.

    3 channels: RGB; 4: B, G, R, 255 (Qt's RGB32)."""
    h, w = frame_shape
    size = n_slots * h * w * channels
    if shared and _shm_room() >= size:
        shm = shared_memory.SharedMemory(create=True, size=max(size, 1))
        pool = np.ndarray((n_slots, h, w, channels), dtype=np.uint8, buffer=shm.buf).view(SharedFrames)
        pool._shm = shm
        return pool, shm
    return np.empty((n_slots, h, w, channels), dtype=np.uint8), None


def _shm_room() -> int:
    # A container's /dev/shm is often 64 MiB: writing past it kills the process with SIGBUS.
    if not sys.platform.startswith("linux"):
        return 1 << 62
    try:
        st = os.statvfs("/dev/shm")
    except OSError:
        return 0
    return st.f_bavail * st.f_frsize // 2


def read_frame_into(recording, index: int, pool: np.ndarray, slot: int) -> None:
    """Decode frame ``index`` into ``pool[slot]`` through h5py (RGB slots: no intermediate copy)."""
    n = recording.n_frames
    if not 0 <= index < n:
        raise IndexError(f"frame {index} out of range: {recording.path} has {n} frames")
    if pool.shape[-1] == 4:
        import cv2

        cv2.cvtColor(recording.stream("video").data[index], cv2.COLOR_RGB2BGRA, dst=pool[slot])
        return
    recording.stream("video").data.read_direct(pool, np.s_[index:index + 1], np.s_[slot:slot + 1])


def _write(stream, message) -> None:
    data = pickle.dumps(message, protocol=pickle.HIGHEST_PROTOCOL)
    stream.write(struct.pack("<Q", len(data)) + data)
    stream.flush()


def _read(stream):
    """The next message, or None at the end of the stream."""
    header = stream.read(8)
    if len(header) < 8:
        return None
    (size,) = struct.unpack("<Q", header)
    data = stream.read(size)
    return pickle.loads(data) if len(data) == size else None


class DecoderProcess:
    """The helper process, seen from the frame cache's worker thread (one call at a time).

    It is started as ``python -m usdemo.recording.decoder`` rather than through
    multiprocessing, which would run the caller's main script again in the child (and
    fail in any script without a ``__main__`` guard). Messages are pickles over its
    stdin and stdout; a reader thread waits on stdout (releasing the GIL).
    """

    def __init__(self, path: str, shm: shared_memory.SharedMemory, pool_shape: tuple[int, ...], h5py: bool = False):
        env = {**MALLOC_ENV, **os.environ}  # a setting of the user's own wins
        package_root = str(Path(usdemo.__file__).resolve().parents[1])
        env["PYTHONPATH"] = os.pathsep.join([package_root] + ([env["PYTHONPATH"]] if env.get("PYTHONPATH") else []))
        self._child = subprocess.Popen(
            [sys.executable, "-m", "usdemo.recording.decoder"], stdin=subprocess.PIPE, stdout=subprocess.PIPE, env=env,
        )  # fmt: skip
        self._replies: queue.Queue = queue.Queue()
        self.ready = False
        self.failed: str | None = None
        _write(self._child.stdin, (str(path), shm.name, tuple(pool_shape), bool(h5py)))
        self._reader = threading.Thread(target=self._read_replies, name="usdemo-decoder-replies", daemon=True)
        self._reader.start()

    def _read_replies(self) -> None:
        while (message := _read(self._child.stdout)) is not None:
            self._replies.put(message)
        self._replies.put(("stopped", "it exited"))

    def _take(self, message) -> None:
        if message[0] == "ready":
            self.ready = True
        else:
            self.ready = False
            self.failed = f"the frame decoder process stopped ({message[1]})"

    def poll_ready(self) -> bool:
        """True once the process has opened the recording (never blocks)."""
        if not self.ready and self.failed is None:
            try:
                self._take(self._replies.get_nowait())
            except queue.Empty:
                pass
        return self.ready

    def _call(self, message: tuple):
        try:
            _write(self._child.stdin, message)
            reply = self._replies.get(timeout=CALL_TIMEOUT_S)
        except (OSError, ValueError, queue.Empty) as exc:
            reply = ("stopped", str(exc) or "no answer")
        if reply[0] == "stopped":
            self._take(reply)
            raise ChildProcessError(self.failed)
        return reply

    def decode(self, index: int, slot: int) -> None:
        """Decode frame ``index`` into pool slot ``slot``; UsdemoError if it is unreadable."""
        _, error = self._call(("frame", int(index), int(slot)))
        if error is not None:
            raise UsdemoError(error)

    def decode_many(self, pairs: list[tuple[int, int]]) -> list[str | None]:
        """Decode frames into slots, ``(index, slot)`` pairs, in parallel in the process;
        per pair None or why that frame cannot be read."""
        _, errors = self._call(("frames", [(int(i), int(s)) for i, s in pairs]))
        return errors

    def read_window(self, t0: float, t1: float):
        _, window, errors = self._call(("window", float(t0), float(t1)))
        return window, errors

    def close(self) -> None:
        try:
            _write(self._child.stdin, ("stop",))
            self._child.stdin.close()
        except (OSError, ValueError):
            pass
        try:
            self._child.wait(timeout=2)
        except subprocess.TimeoutExpired:
            self._child.kill()
            self._child.wait(timeout=2)
        self._reader.join(timeout=2)
        self._child.stdout.close()


def _attach(name: str) -> shared_memory.SharedMemory:
    """Map the parent's block without adopting it: it is the parent's to remove."""
    if sys.version_info >= (3, 13):
        return shared_memory.SharedMemory(name=name, track=False)
    from multiprocessing import resource_tracker

    shm = shared_memory.SharedMemory(name=name)
    # Before 3.13 attaching registers the block with this process's resource tracker,
    # which would remove it (and warn of a leak) when this process exits.
    resource_tracker.unregister(shm._name, "shared_memory")
    return shm


def _serve(requests, replies) -> None:
    from usdemo.recording.signal_window import WindowReader
    from usdemo.recording import Recording

    from usdemo.recording.chunks import FrameDecoder

    path, shm_name, pool_shape, use_h5py = _read(requests)
    try:
        rec = Recording.open(path)
        shm = _attach(shm_name)
    except (UsdemoError, OSError) as exc:
        _write(replies, ("stopped", str(exc)))
        return
    pool = np.ndarray(pool_shape, dtype=np.uint8, buffer=shm.buf)
    reader = WindowReader(rec)
    decoder = None if use_h5py else FrameDecoder(rec)
    _write(replies, ("ready", None))
    try:
        while (message := _read(requests)) is not None and message[0] != "stop":
            if message[0] == "frame":
                _, index, slot = message
                try:
                    if decoder is None:
                        read_frame_into(rec, index, pool, slot)
                    else:
                        error = decoder.decode_into([(index, slot)], pool)[0]
                        if error is not None:
                            raise ValueError(error)
                    _write(replies, ("frame", None))
                except (UsdemoError, OSError, ValueError, IndexError) as exc:
                    _write(replies, ("frame", f"frame {index} cannot be read ({exc})"))
            elif message[0] == "frames":
                pairs = message[1]
                if decoder is None:
                    errors = []
                    for index, slot in pairs:
                        try:
                            read_frame_into(rec, index, pool, slot)
                            errors.append(None)
                        except (UsdemoError, OSError, ValueError, IndexError) as exc:
                            errors.append(f"frame {index} cannot be read ({exc})")
                else:
                    errors = [None if e is None else f"frame {i} cannot be read ({e})"
                              for (i, _), e in zip(pairs, decoder.decode_into(pairs, pool))]
                _write(replies, ("frames", errors))
            elif message[0] == "window":
                window, errors = reader.read(message[1], message[2])
                _write(replies, ("window", window, errors))
    finally:
        if decoder is not None:
            decoder.close()
        del pool
        shm.close()
        rec.close()


def main() -> None:
    signal.signal(signal.SIGINT, signal.SIG_IGN)  # Ctrl+C in a terminal is the parent's to handle
    try:
        os.nice(DECODER_NICE)
    except (AttributeError, OSError):
        pass  # no os.nice (Windows), or not allowed: decode at the GUI's priority
    replies = os.fdopen(os.dup(sys.stdout.fileno()), "wb")
    os.dup2(sys.stderr.fileno(), sys.stdout.fileno())  # a stray print must not corrupt the replies
    _serve(sys.stdin.buffer, replies)


if __name__ == "__main__":
    main()
