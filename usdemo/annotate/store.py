"""Where labels live, and one person's labels of one recording as an editable object.

Layout (the recording itself is never touched)::

    <study>/labels/<session_id>/<annotator>.jsonl               one journal per annotator
    <study>/labels/<session_id>/adjudication/<adjudicator>.jsonl decisions, kept apart
    <study>/labels/<session_id>/merged.csv + merged.json         the derived merge result

Folders are named by the recording's session id, so renaming or moving a recording
inside the study keeps its labels. Without an explicit study the recording's own
folder is the study.
"""

from __future__ import annotations

import contextlib
import hashlib
import os
import re
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from usdemo.annotate.edits import ABSENT, BAD, GOOD, Edit, LabelHistory, check_runs
from usdemo.annotate.journal import Journal, JournalHeader, LabelError, read_journal

LABELS_DIR = "labels"
ADJUDICATION_DIR = "adjudication"
RESERVED_NAMES = {"merged", ADJUDICATION_DIR, "con", "prn", "aux", "nul"} | {f"{p}{i}" for p in ("com", "lpt") for i in range(10)}
_NAME = re.compile(r"^[^\W_][\w.-]{0,63}$")


def validate_name(name: str, what: str = "annotator") -> str:
    """Return ``name`` if it can safely name a journal file, else raise LabelError."""
    if not isinstance(name, str) or not _NAME.match(name) or name.endswith("."):
        raise LabelError(
            f"{what} name {name!r} is not allowed: use 1-64 letters, digits, '.', '_' or '-', "
            "starting with a letter or digit (no spaces or slashes)"
        )
    if name.lower() in RESERVED_NAMES:
        raise LabelError(f"{what} name {name!r} is reserved; choose another")
    return name


def _check_session_id(session_id: str) -> str:
    if not isinstance(session_id, str) or not re.fullmatch(r"[A-Za-z0-9][A-Za-z0-9-]{0,127}", session_id):
        raise LabelError(f"recording session id {session_id!r} cannot name a label folder; the recording's metadata is damaged")
    return session_id


@dataclass(frozen=True)
class RecordingRef:
    """What the label store needs to know about a recording."""

    session_id: str
    n_frames: int
    path: Path | None = None

    @classmethod
    def from_recording(cls, path: str | os.PathLike) -> RecordingRef:
        from usdemo.recording import Recording

        with Recording.open(path) as rec:
            return cls(session_id=_check_session_id(str(rec.session_id)), n_frames=int(rec.n_frames), path=Path(path))


class Event:
    """A list of callbacks: the core's stand-in for a Qt signal (views connect to it)."""

    def __init__(self):
        self._callbacks = []

    def connect(self, callback) -> None:
        self._callbacks.append(callback)

    def disconnect(self, callback) -> None:
        self._callbacks.remove(callback)

    def emit(self, *args) -> None:
        for callback in list(self._callbacks):
            callback(*args)


class AnnotatorLabels:
    """One person's labels of one recording, backed by their journal.

    Every change is one journal line, durable before the method returns; a change that
    would change nothing is not written. ``on_change`` fires ``(start, stop)`` after
    each change, undo and redo. Read-only instances (from :meth:`LabelStore.read`)
    hold no lock and refuse changes.
    """

    def __init__(self, path: Path, header: JournalHeader, ops: list[dict], journal: Journal | None = None):
        self.path = path
        self.header = header
        self._journal = journal
        self._history = LabelHistory(header.n_frames)
        for op in ops:
            try:
                self._history.replay(op)
            except (ValueError, KeyError, TypeError) as exc:
                raise LabelError(
                    f"{path}:{op.get('op', 0) + 1}: label journal op does not replay ({exc}); "
                    "restore the file from a backup or remove that line and the ones after it"
                ) from None
        self._ops = ops
        self.on_change = Event()
        self.own_votes = None  # for an adjudicator: a function giving her own votes as an annotator (or None)

    name = property(lambda self: self.header.annotator)
    role = property(lambda self: self.header.role)
    session_id = property(lambda self: self.header.session_id)
    n_frames = property(lambda self: self.header.n_frames)
    writable = property(lambda self: self._journal is not None and not self._journal.closed)

    @property
    def labels(self) -> np.ndarray:
        """Current labels, int8 (1 good, 0 unacceptable, -1 absent); a read-only view."""
        view = self._history.labels.view()
        view.flags.writeable = False
        return view

    @property
    def ops(self) -> tuple[dict, ...]:
        """Every journal op so far: the audit trail (who, when, what)."""
        return tuple(self._ops)

    @property
    def can_undo(self) -> bool:
        return bool(self._history.undo_stack)

    @property
    def can_redo(self) -> bool:
        return bool(self._history.redo_stack)

    def counts(self) -> dict:
        lab = self._history.labels
        good, bad = int(np.count_nonzero(lab == GOOD)), int(np.count_nonzero(lab == BAD))
        return {"good": good, "bad": bad, "labelled": good + bad, "total": int(lab.size)}

    @property
    def reviews(self) -> list[dict]:
        """The times this person opened review mode on the recording (journal ops, oldest first)."""
        return [op for op in self._ops if op.get("kind") == "review"]

    def note_review(self) -> dict:
        """Record in the journal that this person opened review mode now (who and when)."""
        return self._require_writable().append({"kind": "review"})

    def _require_writable(self) -> Journal:
        if not self.writable:
            raise LabelError(f"labels of {self.name} were opened read-only; open them for labelling to change them")
        return self._journal

    def _commit(self, kind: str, runs, source: str | None, record: dict) -> int | None:
        journal = self._require_writable()
        try:
            runs = check_runs(runs, self.n_frames)
        except ValueError as exc:
            raise LabelError(str(exc)) from None
        self._refuse_own_disputes(runs)
        edit = Edit(op_id=journal.next_op_id, kind=kind, runs=runs, source=source)
        if not edit.changes(self._history.labels):
            return None
        if source:
            record["source"] = source
        # Journal first: if the write fails, the labels in memory do not run ahead of disk.
        journal.append(record)
        self._history.do(edit)
        self.on_change.emit(*edit.span)
        return edit.op_id

    def _refuse_own_disputes(self, runs) -> None:
        """No decision by someone whose own vote is in the count (docs/annotation.md), enforced here, not only in a view."""
        if self.role != "adjudicator" or self.own_votes is None:
            return
        votes = self.own_votes()
        if votes is None:
            return
        for start, stop, value in runs:
            if value == ABSENT:
                continue
            voted = np.flatnonzero(np.asarray(votes[start:stop]) != ABSENT)
            if len(voted):
                first, last = start + int(voted[0]) + 1, start + int(voted[-1]) + 1
                where = f"frame {first}" if first == last else f"frames {first}-{last}"
                raise LabelError(f"{self.name} voted on {where} as an annotator, so cannot decide there: "
                                 "a decision must come from someone whose own vote is not in the count")

    def set_range(self, start: int, stop: int, value: int, source: str | None = None) -> int | None:
        """Label frames ``[start, stop)`` with 1 or 0; returns the op id (None if nothing changed)."""
        if value not in (GOOD, BAD):
            raise LabelError(f"label {value!r} is not 1 (good) or 0 (unacceptable)")
        return self._commit("set", [(start, stop, value)], source, {"kind": "set", "start": int(start), "stop": int(stop), "value": int(value)})

    def clear_range(self, start: int, stop: int, source: str | None = None) -> int | None:
        """Remove the labels of frames ``[start, stop)``."""
        return self._commit("clear", [(start, stop, ABSENT)], source, {"kind": "clear", "start": int(start), "stop": int(stop), "value": None})

    def set_runs(self, runs, source: str | None = None) -> int | None:
        """Apply many ``(start, stop, value)`` runs (value -1 clears) as one action, one line."""
        runs = list(runs)
        try:
            checked = check_runs(runs, self.n_frames)
        except ValueError as exc:
            raise LabelError(str(exc)) from None
        payload = [[s, e, None if v == ABSENT else v] for s, e, v in checked]
        return self._commit("batch", checked, source, {"kind": "batch", "runs": payload})

    def _step(self, kind: str) -> tuple[int, int] | None:
        journal = self._require_writable()
        stack = self._history.undo_stack if kind == "undo" else self._history.redo_stack
        if not stack:
            return None
        target = stack[-1]
        start, stop = target.span
        journal.append({"kind": kind, "target": target.op_id, "start": start, "stop": stop, "value": None})
        (self._history.undo if kind == "undo" else self._history.redo)()
        self.on_change.emit(start, stop)
        return start, stop

    def undo(self) -> tuple[int, int] | None:
        """Undo the last change (a journal line of its own); returns the range it touched."""
        return self._step("undo")

    def redo(self) -> tuple[int, int] | None:
        return self._step("redo")

    def batch(self):
        """A block whose changes are fsynced once at its end (bulk writers only)."""
        return self._require_writable().batch()

    def close(self) -> None:
        if self._journal is not None:
            self._journal.close()

    def __enter__(self) -> AnnotatorLabels:
        return self

    def __exit__(self, *exc) -> None:
        self.close()


class LabelStore:
    """The ``labels`` folder of a study: finds, opens and lists label journals."""

    def __init__(self, root: str | os.PathLike):
        self.root = Path(root)

    @classmethod
    def for_study(cls, study: str | os.PathLike) -> LabelStore:
        return cls(Path(study) / LABELS_DIR)

    @classmethod
    def for_recording(cls, recording: str | os.PathLike, study: str | os.PathLike | None = None) -> LabelStore:
        from usdemo.study_paths import default_study_root

        return cls.for_study(study if study is not None else default_study_root(recording))

    def folder(self, session_id: str) -> Path:
        return self.root / _check_session_id(session_id)

    def journal_path(self, session_id: str, name: str, role: str = "annotator") -> Path:
        folder = self.folder(session_id)
        if role == "adjudicator":
            folder = folder / ADJUDICATION_DIR
        return folder / f"{validate_name(name, role)}.jsonl"

    def names(self, session_id: str, role: str = "annotator") -> list[str]:
        """Who has labels (or adjudications, with ``role='adjudicator'``) for this recording."""
        folder = self.folder(session_id)
        if role == "adjudicator":
            folder = folder / ADJUDICATION_DIR
        if not folder.is_dir():
            return []
        return sorted(p.stem for p in folder.glob("*.jsonl") if p.is_file() and _NAME.match(p.stem))

    def _header(self, ref: RecordingRef, name: str, role: str) -> JournalHeader:
        return JournalHeader(
            session_id=_check_session_id(ref.session_id),
            n_frames=int(ref.n_frames),
            annotator=validate_name(name, role),
            role=role,
            recording=ref.path.name if ref.path else "",
        )

    def open(self, ref: RecordingRef, name: str, role: str = "annotator") -> AnnotatorLabels:
        """Open (creating if new) ``name``'s labels of the recording for labelling."""
        path = self.journal_path(ref.session_id, name, role)
        journal = Journal.open(path, self._header(ref, name, role))
        try:
            labels = AnnotatorLabels(path, journal.header, journal.ops, journal)
        except BaseException:
            journal.close()
            raise
        if role == "adjudicator":
            own = self.journal_path(ref.session_id, name, "annotator")
            # Read at each decision: she may vote (in another window) after opening her decisions.
            labels.own_votes = lambda: self.read(ref, name, "annotator").labels if own.is_file() else None
        return labels

    def read(self, ref: RecordingRef, name: str, role: str = "annotator") -> AnnotatorLabels:
        """``name``'s labels, read-only (no lock taken; safe while they label)."""
        path = self.journal_path(ref.session_id, name, role)
        if not path.exists():
            known = ", ".join(self.names(ref.session_id, role)) or "nobody yet"
            raise LabelError(f"no labels by {role} {name!r} for recording {ref.session_id} in {self.root} (labelled by: {known})")
        header, ops = read_journal(path)
        Journal._check_matches(path, header, self._header(ref, name, role))
        return AnnotatorLabels(path, header, ops)

    def matrix(self, ref: RecordingRef, names: list[str] | None = None, role: str = "annotator") -> tuple[list[str], np.ndarray]:
        """Labels of several people as an (n_frames, n_people) int8 matrix, -1 where absent."""
        names = self.names(ref.session_id, role) if names is None else [validate_name(n, role) for n in names]
        out = np.full((int(ref.n_frames), len(names)), ABSENT, dtype=np.int8)
        for j, name in enumerate(names):
            out[:, j] = self.read(ref, name, role).labels
        return names, out

    def digest(self, session_id: str, name: str, role: str = "annotator") -> dict:
        """sha256 and op count of a journal, to tell later whether a merge is stale."""
        path = self.journal_path(session_id, name, role)
        raw = path.read_bytes()
        return {"name": name, "sha256": hashlib.sha256(raw).hexdigest(), "n_ops": max(raw.count(b"\n") - 1, 0)}


@contextlib.contextmanager
def open_labels(recording: str | os.PathLike, annotator: str, study: str | os.PathLike | None = None, role: str = "annotator"):
    """``with open_labels(rec_path, 'alice') as labels:`` for scripts and the CLI."""
    ref = RecordingRef.from_recording(recording)
    labels = LabelStore.for_recording(recording, study).open(ref, annotator, role)
    try:
        yield labels
    finally:
        labels.close()
