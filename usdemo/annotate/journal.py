"""The append-only label journal: one JSON object per line, a header line first.

A journal holds one person's labelling of one recording. Every change is appended as
one line and made durable (``flush`` + ``fsync``) before the call returns, so a crash
loses at most the change being written. A crash in the middle of a line leaves a torn
last line; reading ignores it with a :class:`JournalWarning`, and opening for writing
moves the torn bytes to ``<journal>.torn-<time>`` and truncates, so the file stays a
clean sequence of complete lines. Anything else that does not parse is corruption and
is reported, never skipped, because later undo/redo lines refer to earlier ones.
"""

from __future__ import annotations

import contextlib
import json
import os
import sys
import warnings
from dataclasses import dataclass
from datetime import datetime, timezone
from pathlib import Path

from usdemo.errors import UsdemoError

FORMAT = "usdemo-labels"
FORMAT_VERSION = 1
ROLES = ("annotator", "adjudicator")
OP_KINDS = ("set", "clear", "batch", "undo", "redo", "review")  # review: who opened review mode, and when (t)


class LabelError(UsdemoError):
    """Labels that cannot be read, written or imported as asked."""


class JournalWarning(UserWarning):
    """A journal was readable but not perfect (a torn last line was ignored)."""


def utc_now() -> str:
    return datetime.now(timezone.utc).isoformat(timespec="milliseconds").replace("+00:00", "Z")


@dataclass(frozen=True)
class JournalHeader:
    session_id: str
    n_frames: int
    annotator: str
    role: str = "annotator"
    recording: str = ""
    created: str = ""

    def to_record(self) -> dict:
        return {
            "format": FORMAT,
            "version": FORMAT_VERSION,
            "session_id": self.session_id,
            "n_frames": self.n_frames,
            "annotator": self.annotator,
            "role": self.role,
            "recording": self.recording,
            "created": self.created or utc_now(),
        }

    @classmethod
    def from_record(cls, rec: dict, path: Path) -> JournalHeader:
        if not isinstance(rec, dict) or rec.get("format") != FORMAT:
            raise LabelError(f"{path} is not a usdemo label journal (its first line is not a usdemo-labels header)")
        if rec.get("version") != FORMAT_VERSION:
            raise LabelError(f"{path} is label journal version {rec.get('version')}; this usdemo reads version {FORMAT_VERSION}: upgrade usdemo")
        try:
            header = cls(
                session_id=str(rec["session_id"]),
                n_frames=int(rec["n_frames"]),
                annotator=str(rec["annotator"]),
                role=str(rec.get("role", "annotator")),
                recording=str(rec.get("recording", "")),
                created=str(rec.get("created", "")),
            )
        except (KeyError, TypeError, ValueError) as exc:
            raise LabelError(f"{path}: the header line lacks {exc}; the journal is damaged, restore it from a backup") from None
        if header.role not in ROLES or header.n_frames < 0:
            raise LabelError(f"{path}: the header line is invalid (role {header.role!r}, n_frames {header.n_frames})")
        return header


def _valid_op(rec: object, expected_id: int) -> str | None:
    """Why ``rec`` is not a well-formed op line with id ``expected_id`` (None when it is)."""
    if not isinstance(rec, dict):
        return "not a JSON object"
    if rec.get("op") != expected_id:
        return f"op id {rec.get('op')!r} where {expected_id} was expected (a line is missing or repeated)"
    kind = rec.get("kind")
    if kind not in OP_KINDS:
        return f"unknown op kind {kind!r}"
    if kind in ("undo", "redo") and not isinstance(rec.get("target"), int):
        return f"{kind} without a target op id"
    if kind == "batch" and not isinstance(rec.get("runs"), list):
        return "batch without runs"
    if kind in ("set", "clear") and not (isinstance(rec.get("start"), int) and isinstance(rec.get("stop"), int)):
        return f"{kind} without integer start/stop"
    return None


def _split_lines(raw: bytes) -> tuple[list[bytes], bytes]:
    """Complete lines (without newlines) and the bytes after the last newline."""
    cut = raw.rfind(b"\n") + 1
    return raw[:cut].split(b"\n")[:-1], raw[cut:]


def parse_journal(raw: bytes, path: Path) -> tuple[JournalHeader, list[dict], bytes, bool]:
    """Parse journal bytes into (header, ops, torn tail bytes, tail_is_complete_op).

    A last line without its newline that still parses as the next op was fully
    written (the crash hit between the line and its newline): it is kept.
    """
    lines, tail = _split_lines(raw)
    if not lines:
        raise LabelError(f"{path} has no complete header line; it is not a usdemo label journal")
    try:
        header = JournalHeader.from_record(json.loads(lines[0]), path)
    except json.JSONDecodeError:
        raise LabelError(f"{path} is not a usdemo label journal (its first line is not JSON)") from None
    ops: list[dict] = []
    for lineno, line in enumerate(lines[1:], start=2):
        try:
            rec = json.loads(line)
        except (json.JSONDecodeError, UnicodeDecodeError):
            rec, why = None, "not valid JSON"
        else:
            why = _valid_op(rec, len(ops) + 1)
        if why is not None:
            raise LabelError(
                f"{path}:{lineno}: damaged label journal line ({why}); the file is plain text: "
                "restore it from a backup or remove that line and the ones after it"
            )
        ops.append(rec)
    tail_complete = False
    if tail.strip(b"\0 \t\r"):
        try:
            rec = json.loads(tail)
        except (json.JSONDecodeError, UnicodeDecodeError):
            rec = None
        if rec is not None and _valid_op(rec, len(ops) + 1) is None:
            ops.append(rec)
            tail_complete = True
    return header, ops, tail, tail_complete


def _warn_torn(path: Path, tail: bytes, moved_to: Path | None) -> None:
    where = f"; the bytes were moved to {moved_to.name}" if moved_to else ""
    warnings.warn(
        f"{path}: ignored an incomplete last line ({len(tail)} bytes, from a crash or a writer "
        f"still writing){where}; every earlier label is intact",
        JournalWarning,
        stacklevel=3,
    )


def read_journal(path: str | os.PathLike) -> tuple[JournalHeader, list[dict]]:
    """Read a journal without locking it (for merging and reports)."""
    path = Path(path)
    try:
        raw = path.read_bytes()
    except FileNotFoundError:
        raise LabelError(f"no label journal at {path}") from None
    except OSError as exc:
        raise LabelError(f"cannot read {path}: {exc.strerror}") from None
    header, ops, tail, tail_complete = parse_journal(raw, path)
    if tail and not tail_complete and tail.strip(b"\0 \t\r"):
        _warn_torn(path, tail, None)
    return header, ops


def _fsync_dir(folder: Path) -> None:
    # A new file's name is durable only once its directory is; Windows has no such call.
    if sys.platform == "win32":
        return
    fd = os.open(folder, os.O_RDONLY)
    try:
        os.fsync(fd)
    finally:
        os.close(fd)


def _write_all(fd: int, data: bytes) -> None:
    view = memoryview(data)
    while view:
        view = view[os.write(fd, view):]


class _Lock:
    """An exclusive, non-blocking lock held for as long as a journal is open for writing.

    The operating system drops it when the process dies, so a crash never leaves a
    stale lock behind.
    """

    def __init__(self, path: Path, fd: int):
        self._handle = None
        if sys.platform == "win32":
            import msvcrt

            # Locking a byte of the journal itself would block readers on Windows.
            self._handle = open(path.with_name(path.name + ".lock"), "a+b")  # noqa: SIM115
            try:
                msvcrt.locking(self._handle.fileno(), msvcrt.LK_NBLCK, 1)
            except OSError:
                self._handle.close()
                raise BlockingIOError from None
        else:
            import fcntl

            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)

    def release(self) -> None:
        if self._handle is not None:
            self._handle.close()
            self._handle = None


class Journal:
    """A journal open for appending. Use :meth:`open`; close it (or use ``with``)."""

    def __init__(self, path: Path, fd: int, lock: _Lock, header: JournalHeader, ops: list[dict]):
        self.path = path
        self.header = header
        self.ops = ops
        self._fd: int | None = fd
        self._lock = lock
        self._batch_depth = 0
        self._dirty = False

    @classmethod
    def open(cls, path: str | os.PathLike, header: JournalHeader) -> Journal:
        """Open ``path`` for appending, creating it with ``header`` if it does not exist.

        An existing journal must have been written for the same recording (session id
        and frame count) and person; a torn last line is repaired (see the module doc).
        """
        path = Path(path)
        try:
            path.parent.mkdir(parents=True, exist_ok=True)
            if not path.exists():
                cls._create(path, header)
            fd = os.open(path, os.O_RDWR | os.O_APPEND | getattr(os, "O_BINARY", 0))
        except OSError as exc:  # a read-only study, a full disk: said in one line, and nothing was saved
            from usdemo.errors import describe

            raise LabelError(f"labels cannot be saved in {path.parent}: {describe(exc)}") from None
        lock = None
        try:
            try:
                lock = _Lock(path, fd)
            except BlockingIOError:
                raise LabelError(
                    f"{path} is open for labelling in another window or process; close it there first"
                ) from None
            raw = cls._read_fd(fd)
            found, ops, tail, tail_complete = parse_journal(raw, path)
            cls._check_matches(path, found, header)
            if tail_complete:
                _write_all(fd, b"\n")
                os.fsync(fd)
            elif tail:
                moved = None
                if tail.strip(b"\0 \t\r"):
                    moved = path.with_name(f"{path.name}.torn-{utc_now().replace(':', '')}")
                    moved.write_bytes(tail)
                os.ftruncate(fd, len(raw) - len(tail))
                os.fsync(fd)
                if moved is not None:
                    _warn_torn(path, tail, moved)
        except BaseException:
            if lock is not None:
                lock.release()
            os.close(fd)
            raise
        return cls(path, fd, lock, found, ops)

    @staticmethod
    def _create(path: Path, header: JournalHeader) -> None:
        # Written to a temporary name and renamed, so a crash never leaves a half header.
        tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
        line = json.dumps(header.to_record(), separators=(",", ":")).encode() + b"\n"
        fd = os.open(tmp, os.O_WRONLY | os.O_CREAT | os.O_EXCL | getattr(os, "O_BINARY", 0), 0o644)
        try:
            _write_all(fd, line)
            os.fsync(fd)
        finally:
            os.close(fd)
        try:
            # link() refuses to replace a journal another process created meanwhile.
            os.link(tmp, path)
        except FileExistsError:
            pass
        except OSError:
            if not path.exists():
                os.replace(tmp, path)
        finally:
            with contextlib.suppress(FileNotFoundError):
                os.unlink(tmp)
        _fsync_dir(path.parent)

    @staticmethod
    def _read_fd(fd: int) -> bytes:
        os.lseek(fd, 0, os.SEEK_SET)
        chunks = []
        while chunk := os.read(fd, 1 << 20):
            chunks.append(chunk)
        return b"".join(chunks)

    @staticmethod
    def _check_matches(path: Path, found: JournalHeader, wanted: JournalHeader) -> None:
        if found.session_id != wanted.session_id:
            raise LabelError(
                f"{path} holds labels of recording session {found.session_id}, not {wanted.session_id}; "
                "it is in the wrong folder"
            )
        if found.n_frames != wanted.n_frames:
            raise LabelError(
                f"{path} was written for {found.n_frames} frames but the recording has {wanted.n_frames}; "
                "the recording was changed after labelling, so these labels may not line up with its frames: "
                "restore the original recording, or move this journal aside and label afresh"
            )
        if found.annotator != wanted.annotator or found.role != wanted.role:
            raise LabelError(f"{path} belongs to {found.role} {found.annotator!r}, not {wanted.role} {wanted.annotator!r}")

    @property
    def closed(self) -> bool:
        return self._fd is None

    @property
    def next_op_id(self) -> int:
        return len(self.ops) + 1

    def append(self, record: dict) -> dict:
        """Append one op (its ``op`` id and time are filled in); durable when this returns,
        or, inside :meth:`batch`, when the batch ends."""
        if self._fd is None:
            raise LabelError(f"{self.path} is closed; open the labels again to keep labelling")
        rec = {"op": self.next_op_id, "t": utc_now(), "annotator": self.header.annotator, **record}
        why = _valid_op(rec, self.next_op_id)
        if why is not None:
            raise ValueError(f"refusing to write a malformed op: {why}")
        line = json.dumps(rec, separators=(",", ":")).encode() + b"\n"
        size = os.lseek(self._fd, 0, os.SEEK_END)
        try:
            _write_all(self._fd, line)
            if self._batch_depth:
                self._dirty = True
            else:
                os.fsync(self._fd)
        except OSError as exc:
            # Cut a partly written line off again, or every later line would follow garbage.
            with contextlib.suppress(OSError):
                os.ftruncate(self._fd, size)
            raise LabelError(f"cannot save the label to {self.path}: {exc.strerror}; free disk space or check the folder, then label again") from None
        self.ops.append(rec)
        return rec

    @contextlib.contextmanager
    def batch(self):
        """Defer the fsync of the appends inside to the end of the block (for bulk
        writers such as CSV import and simulated annotators, not for a person)."""
        self._batch_depth += 1
        try:
            yield self
        finally:
            self._batch_depth -= 1
            if not self._batch_depth and self._dirty and self._fd is not None:
                os.fsync(self._fd)
                self._dirty = False

    def close(self) -> None:
        if self._fd is None:
            return
        try:
            if self._dirty:
                os.fsync(self._fd)
        finally:
            self._lock.release()
            os.close(self._fd)
            self._fd = None

    def __enter__(self) -> Journal:
        return self

    def __exit__(self, *exc) -> None:
        self.close()
