"""Video chunks encoded and decoded outside HDF5, in threads that run in parallel.

h5py runs a dataset's filter inside ``Dataset.__setitem__``/``__getitem__`` while it
holds the GIL, one chunk at a time: at 1920x1080 the lz4 filter alone takes most of a
core, so a recorder writing 60 frames/s had one core for everything and dropped
frames. Here a chunk (one frame) is compressed by the ``lz4`` package's block API,
which releases the GIL, in a small thread pool, and the finished bytes are written with
``write_direct_chunk``; reading goes the other way with ``read_direct_chunk``.

The bytes are exactly what the HDF5 LZ4 filter (id 32004, the one hdf5plugin ships)
writes and reads, so the files are the same files: same dataset, same filter, readable
by plain ``h5py + hdf5plugin``. That layout, per chunk::

    8 bytes  big-endian uncompressed size of the chunk
    4 bytes  big-endian block size (the filter's first parameter; 0 there means 1 GiB)
    per block: 4 bytes big-endian compressed size, then the LZ4 block; a block that
               LZ4 cannot shrink is stored as it is, its "compressed" size equal to
               its plain size (the last block may be shorter than the block size)

Datasets stored without a filter take their chunks as plain bytes the same way.
Any other filter (gzip, blosc, zstd...) has no codec here: :func:`codec_for` returns
None and the caller keeps h5py's own path.
"""

from __future__ import annotations

import os
import struct
from collections.abc import Callable
from concurrent.futures import Future, ThreadPoolExecutor

import h5py
import lz4.block
import numpy as np

LZ4_FILTER_ID = 32004
LZ4_DEFAULT_BLOCK = 1 << 30  # the filter's block size when its parameter is 0 or absent
_HEADER = struct.Struct(">QI")
_BLOCK = struct.Struct(">I")


def encode_lz4(data, block_size: int = LZ4_DEFAULT_BLOCK) -> bytes:
    """One chunk's bytes in the HDF5 LZ4 filter's layout (see the module docstring)."""
    raw = memoryview(data).cast("B") if not isinstance(data, (bytes, bytearray)) else memoryview(data)
    n = raw.nbytes
    block = min(int(block_size) or LZ4_DEFAULT_BLOCK, n) or 1
    parts = [_HEADER.pack(n, block)]
    for start in range(0, n, block):
        piece = raw[start:start + block]
        packed = lz4.block.compress(piece, mode="default", store_size=False)
        if len(packed) >= len(piece):  # LZ4 could not shrink it: the filter stores it as it is
            packed = piece
        parts.append(_BLOCK.pack(len(packed)))
        parts.append(packed)
    return b"".join(parts)


def decode_lz4(chunk, expected_size: int | None = None) -> bytes:
    """The plain bytes of one chunk written by the HDF5 LZ4 filter (or :func:`encode_lz4`).

    Raises ValueError on a chunk that does not parse (damaged data).
    """
    buf = memoryview(chunk).cast("B")
    if buf.nbytes < _HEADER.size:
        raise ValueError("lz4 chunk shorter than its header")
    total, block = _HEADER.unpack_from(buf, 0)
    if expected_size is not None and total != expected_size:
        raise ValueError(f"lz4 chunk holds {total} bytes, expected {expected_size}")
    block = min(block or LZ4_DEFAULT_BLOCK, total) or 1
    pos = _HEADER.size
    if total <= block:  # one block: the usual case (one frame per chunk), no joining copy
        return _decode_block(buf, pos, total)[0]
    out = bytearray(total)
    done = 0
    while done < total:
        size = min(block, total - done)
        piece, pos = _decode_block(buf, pos, size)
        out[done:done + size] = piece
        done += size
    return bytes(out)


def _decode_block(buf: memoryview, pos: int, size: int) -> tuple[bytes, int]:
    if pos + _BLOCK.size > buf.nbytes:
        raise ValueError("lz4 chunk cut short")
    (packed,) = _BLOCK.unpack_from(buf, pos)
    pos += _BLOCK.size
    if pos + packed > buf.nbytes:
        raise ValueError("lz4 chunk cut short")
    body = buf[pos:pos + packed]
    if packed == size:
        piece = bytes(body)
    else:
        try:
            piece = lz4.block.decompress(body, uncompressed_size=size)
        except lz4.block.LZ4BlockError as exc:
            raise ValueError(f"lz4 block does not decode ({exc})") from None
        if len(piece) != size:
            raise ValueError(f"lz4 block decoded to {len(piece)} bytes, expected {size}")
    return piece, pos + packed


class ChunkCodec:
    """How one dataset's chunks are encoded and decoded outside HDF5."""

    def __init__(self, name: str, encode: Callable[[memoryview], bytes], decode: Callable[[bytes, int], bytes]):
        self.name = name
        self.encode = encode
        self.decode = decode


def codec_for(ds: h5py.Dataset) -> ChunkCodec | None:
    """The codec for ``ds``'s filter pipeline, or None where only HDF5 can do it.

    Supported: no filter at all, or the LZ4 filter alone (with its block size read from
    the dataset's own filter parameters).
    """
    if ds.chunks is None:
        return None
    dcpl = ds.id.get_create_plist()
    n = dcpl.get_nfilters()
    if n == 0:
        return ChunkCodec("none", lambda raw: bytes(raw), lambda chunk, size: bytes(chunk))
    if n != 1:
        return None
    filter_id, _flags, values, _name = dcpl.get_filter(0)
    if filter_id != LZ4_FILTER_ID:
        return None
    block = int(values[0]) if len(values) else 0
    return ChunkCodec("lz4", lambda raw: encode_lz4(raw, block), decode_lz4)


def default_threads() -> int:
    """Worker threads for chunk codecs: one per core, at least 2, at most 4."""
    return max(2, min(4, os.cpu_count() or 2))


class ChunkPool:
    """A few threads that encode or decode chunks; the work releases the GIL."""

    def __init__(self, threads: int | None = None, name: str = "usdemo-chunks"):
        self.threads = default_threads() if threads is None else max(1, int(threads))
        self._pool = ThreadPoolExecutor(self.threads, thread_name_prefix=name)

    def encode(self, codec: ChunkCodec, rows: np.ndarray) -> list[Future]:
        """Start encoding each row of ``rows`` (one chunk per row); the array must not change meanwhile."""
        rows = np.ascontiguousarray(rows)
        return [self._pool.submit(codec.encode, memoryview(rows[i]).cast("B")) for i in range(len(rows))]

    def submit(self, fn, *args) -> Future:
        return self._pool.submit(fn, *args)

    def close(self, cancel: bool = False) -> None:
        self._pool.shutdown(wait=not cancel, cancel_futures=cancel)


def write_chunks(ds: h5py.Dataset, start: int, encoded: list[Future]) -> None:
    """Write encoded rows as chunks ``start, start+1, ...`` of a dataset chunked one row per chunk.

    The dataset must already be long enough (resize it first).
    """
    tail = (0,) * (ds.ndim - 1)
    for i, fut in enumerate(encoded):
        ds.id.write_direct_chunk((start + i,) + tail, fut.result(), filter_mask=0)


def read_chunk(ds: h5py.Dataset, index: int, codec: ChunkCodec) -> np.ndarray:
    """Row ``index`` of a dataset chunked one row per chunk, read and decoded here.

    Safe to call from several threads: h5py serialises the file access, the decoding
    runs in parallel. Raises ValueError for a chunk that does not decode.
    """
    tail = (0,) * (ds.ndim - 1)
    mask, chunk = ds.id.read_direct_chunk((index,) + tail)
    shape = ds.shape[1:]
    size = int(np.prod(shape, dtype=np.int64)) * ds.dtype.itemsize
    if mask != 0:  # a filter was skipped when this chunk was written: it is stored plain
        plain = bytes(chunk)
    else:
        plain = codec.decode(chunk, size)
    if len(plain) != size:
        raise ValueError(f"chunk {index} of {ds.name} holds {len(plain)} bytes, expected {size}")
    return np.frombuffer(plain, dtype=ds.dtype).reshape(shape)


class FrameDecoder:
    """Frames of a recording's ``/video/frames`` read as raw chunks and decoded in parallel.

    Each frame is one chunk: ``read_direct_chunk`` fetches its stored bytes (a short
    read under h5py's lock) and the codec decompresses them with the GIL released, so
    several frames decode at once on several cores while the GUI thread keeps running.
    The array handed back wraps the decompressed buffer itself (read-only, no copy).
    A dataset whose filter has no codec here is read through h5py instead.

    With ``bgrx=True`` each frame comes back as (H, W, 4) uint8 in B, G, R, 255 order:
    the byte layout of Qt's ``QImage.Format_RGB32`` on a little-endian machine, which
    Qt paints without converting (an RGB888 image is converted on every paint, several
    ms at 1080p on the GUI thread). The conversion runs in the decoding threads
    (OpenCV releases the GIL); ``frame[..., 2::-1]`` is the RGB view of it.
    """

    def __init__(self, recording, threads: int | None = None, *, bgrx: bool = False):
        self._ds = recording.stream("video").data
        self.codec = codec_for(self._ds)
        self.bgrx = bool(bgrx)
        self._pool = ChunkPool(threads, name="usdemo-decode")
        self.threads = self._pool.threads

    def _read(self, index: int) -> np.ndarray:
        """Frame ``index`` from its chunk directly, or through h5py when that cannot be done."""
        if self.codec is not None:
            try:
                frame = read_chunk(self._ds, index, self.codec)
                if frame is not None:
                    return frame
            except ValueError:
                raise
            except (OSError, KeyError, RuntimeError):
                pass  # e.g. a chunk never written (fill value): let HDF5 say what is there
        return self._ds[index]

    def _one(self, index: int) -> np.ndarray:
        frame = self._read(index)
        if self.bgrx:
            import cv2

            frame = cv2.cvtColor(frame, cv2.COLOR_RGB2BGRA)  # alpha 255: Qt's RGB32 bytes
        frame.flags.writeable = False
        return frame

    def _one_into(self, index: int, out: np.ndarray) -> None:
        frame = self._read(index)
        if out.shape[-1] == 4:
            import cv2

            cv2.cvtColor(frame, cv2.COLOR_RGB2BGRA, dst=out)  # Qt's RGB32 bytes, written in place
        else:
            np.copyto(out, frame)

    def decode_into(self, pairs, pool: np.ndarray) -> list[str | None]:
        """Decode ``(index, slot)`` pairs in parallel straight into ``pool[slot]`` (RGB, or
        B,G,R,255 when the pool has 4 channels); per pair None or the error's text."""
        futures = [self._pool.submit(self._one_into, int(i), pool[int(s)]) for i, s in pairs]
        errors: list[str | None] = []
        for fut in futures:
            try:
                fut.result()
                errors.append(None)
            except Exception as exc:
                errors.append(str(exc) or type(exc).__name__)
        return errors

    def decode(self, indices) -> list[tuple[int, np.ndarray | BaseException]]:
        """Decode ``indices`` in parallel; (index, frame or the exception) in the order given."""
        futures = [(int(i), self._pool.submit(self._one, int(i))) for i in indices]
        out = []
        for i, fut in futures:
            try:
                out.append((i, fut.result()))
            except Exception as exc:  # reported per frame by the caller
                out.append((i, exc))
        return out

    def close(self) -> None:
        self._pool.close(cancel=True)
