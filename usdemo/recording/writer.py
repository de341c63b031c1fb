"""Writing a recording: one file per session, written once by one thread.

Every dataset the file will ever hold is created in the constructor (SWMR forbids new
objects later). Samples are buffered in memory and written in batches by
:meth:`RecordingWriter.flush`, which runs on its own whenever the oldest unwritten
sample is ``flush_interval_s`` old or the buffers pass ``max_buffer_bytes``; a writer
loop that may go quiet calls :meth:`maybe_flush` to keep that promise. With
``age_from_sample_time`` (the live recorder) the age runs from the sample's acquisition,
not from its append, so a writer that is behind still flushes on time. With
``swmr=True`` a SIGKILL at any moment leaves a file that keeps everything flushed
before it (docs/recording-format.md, "Crash behaviour").

Video frames (one per chunk) are compressed in a few worker threads as they are
appended, by a codec that releases the GIL (usdemo.recording.chunks), and written with
h5py's direct chunk write in the exact bytes of the dataset's HDF5 filter; the flush
waits for them. ``compress_threads=0`` keeps the filter inside h5py's write instead (one
frame at a time, holding the GIL), which is also what any filter without a codec there
uses.

The writer is not thread-safe: the recorder's single writer thread owns it (the
compression threads touch only frame bytes, never the file).
"""

from __future__ import annotations

import datetime
import errno
import json
import shutil
import time
import uuid
from pathlib import Path
from typing import Any

import h5py
import numpy as np

import usdemo
from usdemo.errors import RecordingError
from usdemo.recording import _publish
from usdemo.recording.chunks import ChunkPool, codec_for, write_chunks
from usdemo.recording.compression import canonical_name, filter_kwargs
from usdemo.recording.schema import (
    EVENT_DETAIL_BYTES,
    EVENT_DTYPE,
    EVENT_KIND_BYTES,
    FORMAT,
    FORMAT_VERSION,
    RESERVED_ROOT_ATTRS,
    SIM_FRAME_TRUTH,
    StreamSpec,
    attr_value,
    resolve_streams,
)

LIBVER = ("v110", "latest")  # v110 is the oldest format with SWMR; readable by HDF5 >= 1.10


class DiskFullError(RecordingError):
    """The disk is (nearly) full; the recording was stopped and the file is valid."""


def _clock_pair(t0_monotonic_ns: int | None, t0_utc_ns: int | None) -> tuple[int, int, int]:
    """(t0 on the monotonic clock, UTC of that instant, uncertainty of the pairing in ns)."""
    before = time.monotonic_ns()
    utc = time.time_ns()
    after = time.monotonic_ns()
    now_mono = (before + after) // 2
    mono = now_mono if t0_monotonic_ns is None else int(t0_monotonic_ns)
    if t0_utc_ns is not None:
        return mono, int(t0_utc_ns), 0
    return mono, utc - (now_mono - mono), (after - before) // 2


def _fit_bytes(text: str, size: int) -> bytes:
    raw = text.encode("utf-8")
    if len(raw) <= size:
        return raw
    return raw[: size - 3].decode("utf-8", "ignore").encode("utf-8") + b"..."


class RecordingWriter:
    """Write one recording. See docs/recording-format.md for what goes where."""

    def __init__(
        self,
        path,
        *,
        subject: str,
        operator: str = "",
        notes: str = "",
        frame_shape: tuple[int, int] | None,
        streams: dict[str, dict] | None = None,
        sim: bool | dict[str, tuple[str, tuple[int, ...]]] = False,
        truth_streams=None,
        compression: str = "default",
        swmr: bool = False,
        flush_interval_s: float = 0.5,
        t0_monotonic_ns: int | None = None,
        t0_utc_ns: int | None = None,
        extra_attrs: dict | None = None,
        max_buffer_bytes: int = 64 << 20,
        min_free_bytes: int = 256 << 20,
        compress_threads: int | None = None,
        age_from_sample_time: bool = False,
    ):
        self.path = Path(path)
        _publish.check_new_path(self.path)
        if not isinstance(subject, str) or not subject.strip():
            raise RecordingError(f"{self.path}: a subject pseudonym is required (never a patient's name)")
        if flush_interval_s <= 0:
            raise ValueError("flush_interval_s must be > 0")
        free = shutil.disk_usage(self.path.parent).free
        if free < min_free_bytes:
            raise DiskFullError(
                f"{self.path}: only {free >> 20} MiB free on that disk (a recording needs at least "
                f"{min_free_bytes >> 20} MiB): free some space or record to another disk"
            )
        self.specs: dict[str, StreamSpec] = resolve_streams(frame_shape, streams)
        if not self.specs:
            raise ValueError("a recording needs at least one stream")
        self.compression = canonical_name(compression)
        video_filter = filter_kwargs(self.compression)
        extra_attrs = dict(extra_attrs or {})
        clash = RESERVED_ROOT_ATTRS.intersection(extra_attrs)
        if clash:
            raise ValueError(f"extra_attrs may not set the format's own attributes {sorted(clash)}")
        self.frame_truth = {} if not sim else dict(SIM_FRAME_TRUTH) | (sim if isinstance(sim, dict) else {})
        self.sim = bool(sim)
        # A rig may mix real drivers with simulated twins: only the twins' streams have the
        # phantom's truth (/sim/<stream>/true_t_ns); /sim's truth_streams attribute names them.
        names = list(self.specs) if truth_streams is None else list(truth_streams)
        unknown = sorted(set(names) - set(self.specs))
        if unknown:
            raise ValueError(f"truth_streams {unknown} are not streams of this recording ({sorted(self.specs)})")
        self.truth_streams: tuple[str, ...] = tuple(n for n in self.specs if n in names) if self.sim else ()
        if self.sim and "video" not in self.truth_streams:
            self.frame_truth = {}
        self.swmr = bool(swmr)
        self.flush_interval_s = float(flush_interval_s)
        # A live recorder's t_ns is time.monotonic_ns() - t0_monotonic_ns at acquisition: with
        # this set, a sample's age runs from then, so a writer that falls behind (samples
        # waiting in the recorder's queues) flushes sooner instead of adding the wait to
        # what a crash loses. Imports' times are not on this clock: they keep the default.
        self.age_from_sample_time = bool(age_from_sample_time)
        self.max_buffer_bytes = int(max_buffer_bytes)
        self.min_free_bytes = int(min_free_bytes)
        self.subject = subject.strip()
        self.session_id = str(uuid.uuid4())
        self.t0_monotonic_ns, self.t0_utc_ns, utc_uncertainty = _clock_pair(t0_monotonic_ns, t0_utc_ns)

        self._tmp = _publish.temporary_name(self.path, self.session_id)
        self._published = False
        self._lock_fd: int | None = None
        self._started = False
        self._closed = False
        self._error: str | None = None  # set once writing failed; later calls re-raise it
        self._error_cls: type[RecordingError] = RecordingError
        self._stopped_with_room = False
        self._pending: dict[str, list[np.ndarray]] = {}
        self._encoded: dict[str, list] = {}  # dataset path -> futures of encoded chunks, in row order
        self._codecs: dict = {}  # dataset path -> ChunkCodec, for datasets written chunk by chunk
        self._pool: ChunkPool | None = None
        self._pending_bytes = 0
        self._oldest_pending: float | None = None
        self._last_t_ns = 0
        self.appended: dict[str, int] = {name: 0 for name in self.specs}  # samples given to append()
        self.written: dict[str, int] = {name: 0 for name in self.specs}  # samples flushed to the file
        self.bytes_written = 0  # raw (uncompressed) sample bytes flushed to the file
        self._counters = {name: np.zeros(len(spec.counters), dtype=np.int64) for name, spec in self.specs.items()}
        self._counters_dirty = True
        try:
            self._f = h5py.File(self._tmp, "x", libver=LIBVER)
        except OSError as exc:
            from usdemo.errors import describe_os_error

            exc.filename = str(self.path)  # h5py names the hidden .part file: say the recording
            said = describe_os_error(exc)  # a read-only folder, a full disk: one line, without h5py's internals
            raise RecordingError(said or f"{self.path}: cannot create the file ({exc}): check the folder is writable") from None
        try:
            self._layout(operator, notes, extra_attrs, video_filter, utc_uncertainty)
            self._setup_chunk_writes(compress_threads)
            self._f.flush()
        except BaseException:
            self._f.close()
            _publish.discard(self._tmp)
            raise

    # -- layout ------------------------------------------------------------------
    def _layout(self, operator, notes, extra_attrs, video_filter, utc_uncertainty) -> None:
        f = self._f
        a = f.attrs
        a["format"] = FORMAT
        a["format_version"] = np.int64(FORMAT_VERSION)
        a["session_id"] = self.session_id
        a["created_utc"] = datetime.datetime.now(datetime.timezone.utc).isoformat(timespec="milliseconds")
        a["subject"] = self.subject
        a["operator"] = str(operator)
        a["notes"] = str(notes)
        a["software_version"] = f"usdemo {usdemo.__version__}"
        a["h5py_version"] = h5py.version.version
        a["hdf5_version"] = h5py.version.hdf5_version
        a["t0_monotonic_ns"] = np.int64(self.t0_monotonic_ns)
        a["t0_utc_ns"] = np.int64(self.t0_utc_ns)
        a["clock_utc_uncertainty_ns"] = np.int64(utc_uncertainty)
        a["clock"] = "t_ns = host monotonic ns - t0_monotonic_ns; UTC ns = t0_utc_ns + t_ns"
        a["streams"] = list(self.specs)
        for key, value in extra_attrs.items():
            a[key] = attr_value(value)

        self._ds: dict[str, h5py.Dataset] = {}
        for name, spec in self.specs.items():
            g = f.create_group(name)
            g.attrs["data_name"] = spec.data_name
            g.attrs["source"] = spec.source
            g.attrs["units"] = spec.units
            g.attrs["nominal_rate_hz"] = spec.nominal_rate_hz
            if name == "video":
                g.attrs["compression"] = self.compression
            for key, value in spec.attrs.items():
                g.attrs[key] = attr_value(value)
            rows = spec.rows_per_chunk()
            filters = video_filter if name == "video" else {}
            self._create(f"{name}/{spec.data_name}", spec.dtype, spec.shape, spec.data_rows_per_chunk(), **filters)
            self._create(f"{name}/t_ns", np.int64, (), rows)
            if spec.has_recv:
                self._create(f"{name}/recv_ns", np.int64, (), rows)
            if spec.has_device_t:
                self._create(f"{name}/device_t", spec.device_t_dtype, (), rows)
            if spec.has_seq:
                self._create(f"{name}/seq", np.int64, (), rows)
            c = g.create_dataset("counters", data=self._counters[name])
            c.attrs["names"] = list(spec.counters)
            if name in self.truth_streams:
                self._create(f"sim/{name}/true_t_ns", np.int64, (), rows)
        if self.sim:
            f.require_group("sim").attrs["truth_streams"] = json.dumps(list(self.truth_streams))
        if self.sim and "video" in self.truth_streams:
            for truth, (dtype, shape) in self.frame_truth.items():
                self._create(f"sim/video/{truth}", np.dtype(dtype), tuple(shape), 64)
        self._create("events", EVENT_DTYPE, (), 64)

    def _setup_chunk_writes(self, threads: int | None) -> None:
        frames = self._ds.get("video/frames")
        codec = None if frames is None or threads == 0 else codec_for(frames)
        if codec is not None:
            self._codecs["video/frames"] = codec
            self._pool = ChunkPool(threads, name="usdemo-compress")
        self.video_writer = "parallel" if codec is not None else "serial"  # what the benchmark reports

    def _create(self, path: str, dtype, shape: tuple[int, ...], rows: int, **filters) -> None:
        self._ds[path] = self._f.create_dataset(
            path, shape=(0,) + shape, maxshape=(None,) + shape, dtype=dtype, chunks=(rows,) + shape, **filters
        )

    # -- life cycle ----------------------------------------------------------------
    def start(self) -> None:
        """Freeze the layout; with SWMR, switch SWMR on and publish the file at ``path``.

        Called by the first append/event/flush. Attributes (set_sim_attrs) can no
        longer be added in SWMR mode after this.
        """
        if self._started:
            return
        self._check_open()
        self._started = True
        if self.swmr:
            try:
                self._f.swmr_mode = True
                self._f.flush()
            except OSError as exc:
                self._fail(f"cannot switch to SWMR mode ({exc})")
            self._publish()

    def _publish(self) -> None:
        _publish.publish(self._tmp, self.path)
        self._published = True
        if self.swmr and not self._closed:
            self._lock_fd = _publish.hold_shared_lock(self.path)

    def close(self) -> None:
        """Write what is buffered, mark the file complete, close it. Idempotent."""
        if self._closed:
            return
        try:
            # Stopping at the free-space reserve leaves room for the closing event; after
            # a failed write nothing more is attempted.
            if self._error is None or self._stopped_with_room:
                self.start()
                now = time.monotonic_ns() - self.t0_monotonic_ns
                self._event_row(max(now, self._last_t_ns), "closed", "writer closed the file")
                self._write_pending()
        finally:
            self._closed = True
            self._stop_pool()
            try:
                self._f.close()
                closed_ok = True
            except OSError as exc:
                closed_ok = False
                message = f"{self.path}: closing failed ({str(exc).splitlines()[0]}); what was written is in {self._tmp}"
            _publish.release_lock(self._lock_fd)
            self._lock_fd = None
            if closed_ok and not self._published:
                self._publish()
            elif self._published:
                _publish.discard(self._tmp)
        if not closed_ok:
            raise RecordingError(message)

    def abort(self) -> None:
        """Close without writing anything more (buffered samples are dropped); never raises.

        For a writer that already failed: the file keeps what the last flush wrote.
        """
        if self._closed:
            return
        self._closed = True
        self._pending.clear()
        self._pending_bytes = 0
        self._stop_pool()
        try:
            self._f.close()
            closed_ok = True
        except Exception:
            closed_ok = False
        _publish.release_lock(self._lock_fd)
        self._lock_fd = None
        try:
            if closed_ok and not self._published:
                self._publish()
            elif self._published:
                _publish.discard(self._tmp)
        except RecordingError:
            pass

    def encode_backlog(self) -> int:
        """Frames handed to the compression threads and not compressed yet."""
        return sum(1 for futures in self._encoded.values() for fut in futures if not fut.done())

    def _stop_pool(self) -> None:
        self._encoded.clear()
        if self._pool is not None:
            self._pool.close(cancel=True)
            self._pool = None

    def __enter__(self) -> "RecordingWriter":
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def _ready(self) -> None:
        self._check_open()
        self.start()

    def _check_open(self) -> None:
        if self._closed:
            raise RecordingError(f"{self.path}: the recording is already closed")
        if self._error is not None:
            raise self._error_cls(f"{self.path}: {self._error}")

    # -- data ----------------------------------------------------------------------
    def to_recording_ns(self, monotonic_ns) -> np.ndarray | int:
        """Host ``time.monotonic_ns()`` value(s) on the recording clock (ns since t0)."""
        out = np.asarray(monotonic_ns, dtype=np.int64) - self.t0_monotonic_ns
        return int(out) if out.ndim == 0 else out

    def append(self, stream: str, data, t_ns, *, recv_ns=None, device_t=None, seq=None, true_t_ns=None,
               copy: bool = True) -> None:
        """Append k samples: ``data`` (k, *shape) or one sample (*shape); times (k,).

        ``recv_ns``, ``device_t``, ``seq`` are given exactly when the stream was created
        with them; ``true_t_ns`` exactly when the stream has truth (sim=True, in truth_streams).
        ``copy=False`` hands ``data`` over: the caller promises never to change it (the
        recorder's freshly stacked frames), which saves copying every frame once more.
        """
        self._ready()
        spec = self.specs.get(stream)
        if spec is None:
            raise ValueError(f"no stream {stream!r} in this recording; it has {sorted(self.specs)}")
        data = np.asarray(data)
        if data.shape == spec.shape:
            data = data[None]
        if data.shape[1:] != spec.shape:
            raise ValueError(f"{stream}: samples must have shape {spec.shape}, got {data.shape[1:]}")
        if spec.dtype == np.uint8 and data.dtype != np.uint8:
            raise ValueError(f"{stream}: samples must be uint8, got {data.dtype}")
        k = len(data)
        columns = {spec.data_name: data.astype(spec.dtype, copy=False), "t_ns": self._column(stream, "t_ns", t_ns, k, np.int64)}
        for name, value, wanted, dtype in (
            ("recv_ns", recv_ns, spec.has_recv, np.int64),
            ("device_t", device_t, spec.has_device_t, spec.device_t_dtype),
            ("seq", seq, spec.has_seq, np.int64),
        ):
            if (value is not None) != wanted:
                flag = {"recv_ns": "has_recv", "device_t": "has_device_t", "seq": "has_seq"}[name]
                raise ValueError(f"{stream}: {name} is {'required' if wanted else 'not declared'} ({flag}={wanted})")
            if wanted:
                columns[name] = self._column(stream, name, value, k, dtype)
        has_truth = stream in self.truth_streams
        if (true_t_ns is not None) != has_truth:
            raise ValueError(f"{stream}: true_t_ns {'is required in a simulated recording' if has_truth else 'only goes in sim=True files' if not self.sim else 'is not declared (not in truth_streams)'}")
        if k == 0:
            return
        for name, column in columns.items():
            self._queue(f"{stream}/{name}", column, copy=copy or name != spec.data_name)
        if has_truth:
            self._queue(f"sim/{stream}/true_t_ns", self._column(stream, "true_t_ns", true_t_ns, k, np.int64))
        self.appended[stream] += k
        self._last_t_ns = max(self._last_t_ns, int(columns["t_ns"].max()))
        if self.age_from_sample_time:
            acquired = (self.t0_monotonic_ns + int(columns["t_ns"].min())) * 1e-9
            self._oldest_pending = acquired if self._oldest_pending is None else min(self._oldest_pending, acquired)
        self.maybe_flush()

    @staticmethod
    def _column(stream: str, name: str, value, k: int, dtype) -> np.ndarray:
        column = np.atleast_1d(np.asarray(value))
        if column.shape != (k,):
            raise ValueError(f"{stream}: {name} must have shape ({k},), got {column.shape}")
        if np.dtype(dtype).kind == "i" and column.dtype.kind == "f":
            column = np.round(column)
        return column.astype(dtype, copy=False)

    def event(self, t_ns: int, kind: str, detail: str = "") -> None:
        """Record that something happened (start, stop, disconnect, drop, marker, ...)."""
        self._ready()
        if not kind or len(kind.encode("utf-8")) > EVENT_KIND_BYTES:
            raise ValueError(f"event kind must be 1-{EVENT_KIND_BYTES} bytes, got {kind!r}")
        self._event_row(int(t_ns), kind, detail)
        self.maybe_flush()

    def _event_row(self, t_ns: int, kind: str, detail: str) -> None:
        row = np.zeros(1, dtype=EVENT_DTYPE)
        row[0] = (t_ns, kind.encode("utf-8"), _fit_bytes(str(detail), EVENT_DETAIL_BYTES))
        self._queue("events", row)
        self._last_t_ns = max(self._last_t_ns, t_ns)

    def set_counters(self, stream: str, counters: dict[str, Any]) -> None:
        """Set a stream's counters (written at the next flush).

        Integer values of known counter names are stored; non-numeric values (a
        driver's ``last_error``, ``connected``) are skipped; an unknown integer name
        is an error, so a misspelt counter is not silently lost. ``written`` is the
        writer's own count and cannot be set.
        """
        spec = self.specs.get(stream)
        if spec is None:
            raise ValueError(f"no stream {stream!r} in this recording")
        for key, value in counters.items():
            if isinstance(value, (str, bool)) or value is None:
                continue
            if key == "written":
                continue
            if key not in spec.counters:
                raise ValueError(f"{stream}: unknown counter {key!r}; known: {list(spec.counters)} (declare extras in streams[...]['counters'])")
            self._counters[stream][spec.counters.index(key)] = int(value)
        self._counters_dirty = True

    def write_frame_truth(self, **arrays) -> None:
        """Append per-frame ground truth to /sim/video/<name> (one row per frame)."""
        self._ready()
        if not self.frame_truth or "video" not in self.specs:
            raise ValueError("frame truth needs a simulated recording (sim=True) with a video stream")
        for name, value in arrays.items():
            if name not in self.frame_truth:
                raise ValueError(f"unknown frame truth {name!r}; declare it as sim={{{name!r}: (dtype, shape)}}")
            dtype, shape = self.frame_truth[name]
            value = np.asarray(value, dtype=dtype)
            if value.shape == tuple(shape):
                value = value[None]
            if value.shape[1:] != tuple(shape):
                raise ValueError(f"frame truth {name!r} rows must have shape {tuple(shape)}, got {value.shape[1:]}")
            self._queue(f"sim/video/{name}", value)
        self.maybe_flush()

    def set_sim_attrs(self, **attrs) -> None:
        """Attributes of /sim, stored as JSON text (in SWMR mode: before :meth:`start`)."""
        if not self.sim:
            raise ValueError("set_sim_attrs needs a simulated recording (sim=True)")
        self._check_open()
        if self.swmr and self._started:
            raise RuntimeError("SWMR files cannot take new attributes once started: call set_sim_attrs before the first append")
        group = self._f.require_group("sim")
        for key, value in attrs.items():
            group.attrs[key] = json.dumps(value)

    def _queue(self, path: str, rows: np.ndarray, copy: bool = True) -> None:
        # A copy: callers may reuse their buffers (a capture loop refilling one frame
        # array) before the flush writes these rows.
        rows = np.array(rows, copy=True) if copy else np.ascontiguousarray(rows)
        codec = self._codecs.get(path)
        if codec is not None:
            # compressed now, in the pool; the flush writes the finished chunks in order
            self._encoded.setdefault(path, []).extend(self._pool.encode(codec, rows))
        self._pending.setdefault(path, []).append(rows)
        self._pending_bytes += rows.nbytes
        if self._oldest_pending is None:
            self._oldest_pending = time.monotonic()

    # -- flushing ------------------------------------------------------------------
    def maybe_flush(self) -> bool:
        """Flush if the flushing policy says so; True if it did."""
        due = self._pending_bytes >= self.max_buffer_bytes or (
            self._oldest_pending is not None and time.monotonic() - self._oldest_pending >= self.flush_interval_s
        )
        if due:
            self.flush()
        return due

    def flush(self) -> None:
        """Write everything buffered and make it durable against a crash of this process."""
        self._ready()
        self._write_pending()
        free = shutil.disk_usage(self.path.parent).free
        if free < self.min_free_bytes:
            now = max(time.monotonic_ns() - self.t0_monotonic_ns, self._last_t_ns)
            self._event_row(now, "disk_full", f"stopped with {free >> 20} MiB free")
            self._write_pending()
            self._error = f"disk full ({free >> 20} MiB free in {self.path.parent}); the recording was stopped and the file is valid"
            self._error_cls = DiskFullError
            self._stopped_with_room = True
            raise DiskFullError(f"{self.path}: {self._error}")

    def _write_pending(self) -> None:
        try:
            for path, parts in self._pending.items():
                ds = self._ds[path]
                n = ds.shape[0]
                encoded = self._encoded.pop(path, None)
                if encoded is not None:
                    k = sum(len(p) for p in parts)
                    ds.resize(n + k, axis=0)
                    write_chunks(ds, n, encoded)
                    self.bytes_written += sum(p.nbytes for p in parts)
                    continue
                rows = parts[0] if len(parts) == 1 else np.concatenate(parts)
                ds.resize(n + len(rows), axis=0)
                ds[n:] = rows
                if path != "events":
                    self.bytes_written += rows.nbytes
            for stream, spec in self.specs.items():
                t = self._ds[f"{stream}/t_ns"]
                counters = self._counters[stream]
                written = spec.counters.index("written")
                self.written[stream] = t.shape[0]
                if counters[written] != t.shape[0]:
                    counters[written] = t.shape[0]
                    self._counters_dirty = True
            if self._counters_dirty:
                for stream in self.specs:
                    self._f[f"{stream}/counters"][...] = self._counters[stream]
                self._counters_dirty = False
            self._f.flush()
        except OSError as exc:
            text = str(exc).splitlines()[0] if str(exc) else type(exc).__name__
            if exc.errno == errno.ENOSPC or "errno = 28" in text or "no space" in text.lower():
                self._error_cls = DiskFullError
                self._fail(f"disk full while writing ({text}); the file keeps what was flushed before")
            self._fail(f"writing failed ({text}); the file keeps what was flushed before")
        finally:
            self._pending.clear()
            self._encoded.clear()
            self._pending_bytes = 0
            self._oldest_pending = None

    def _fail(self, message: str) -> None:
        self._error = message
        raise self._error_cls(f"{self.path}: {message}; run `usdemo recover {self.path}` if it does not open")

    # -- sizes ---------------------------------------------------------------------
    def file_size(self) -> int:
        """Bytes the file takes on disk now."""
        for p in (self._tmp, self.path):
            try:
                return p.stat().st_size
            except FileNotFoundError:
                continue
        return 0
