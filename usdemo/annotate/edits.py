"""Label edits as command objects, and the undo/redo history they live on.

A label is 1 (good), 0 (unacceptable) or -1 (absent) per frame. An :class:`Edit` sets
one or more ranges ``[start, stop)`` to a value and remembers what was there, so it can
be reverted. :class:`LabelHistory` applies edits, undoes and redoes them; replaying a
journal's ops through it rebuilds both the labels and the undo/redo stacks exactly as
they were when the journal was last written, so Ctrl+Z works across sessions.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from usdemo.runs import find_runs

GOOD, BAD, ABSENT = 1, 0, -1
LABEL_VALUES = (GOOD, BAD)


@dataclass
class Edit:
    """One user action: set (or clear, value -1) each run ``(start, stop, value)``."""

    op_id: int
    kind: str
    runs: tuple[tuple[int, int, int], ...]
    source: str | None = None
    _before: list[np.ndarray] = field(default_factory=list, repr=False)

    @property
    def span(self) -> tuple[int, int]:
        """The smallest range covering every run (what a view must redraw)."""
        return min(r[0] for r in self.runs), max(r[1] for r in self.runs)

    def apply(self, labels: np.ndarray) -> None:
        self._before = [labels[start:stop].copy() for start, stop, _ in self.runs]
        for start, stop, value in self.runs:
            labels[start:stop] = value

    def revert(self, labels: np.ndarray) -> None:
        for (start, stop, _), before in zip(reversed(self.runs), reversed(self._before)):
            labels[start:stop] = before

    def changes(self, labels: np.ndarray) -> bool:
        """Whether applying this edit to ``labels`` would change anything."""
        return any(np.any(labels[start:stop] != value) for start, stop, value in self.runs)

    @classmethod
    def from_op(cls, op: dict) -> Edit:
        kind = op["kind"]
        if kind == "set":
            runs = ((op["start"], op["stop"], int(op["value"])),)
        elif kind == "clear":
            runs = ((op["start"], op["stop"], ABSENT),)
        elif kind == "batch":
            runs = tuple((int(s), int(e), ABSENT if v is None else int(v)) for s, e, v in op["runs"])
        else:
            raise ValueError(f"op kind {kind!r} is not an edit")
        return cls(op_id=op["op"], kind=kind, runs=runs, source=op.get("source"))


def check_runs(runs, n_frames: int) -> tuple[tuple[int, int, int], ...]:
    """Validate ``(start, stop, value)`` runs; raises ValueError naming the bad one."""
    out = []
    for start, stop, value in runs:
        start, stop = int(start), int(stop)
        if not 0 <= start < stop <= n_frames:
            raise ValueError(f"frames [{start}, {stop}) are not a non-empty range inside the recording's {n_frames} frames")
        if value not in (GOOD, BAD, ABSENT):
            raise ValueError(f"label {value!r} is not 1 (good), 0 (unacceptable) or -1 (absent)")
        out.append((start, stop, int(value)))
    if not out:
        raise ValueError("an edit needs at least one range")
    return tuple(out)


def runs_of(labels: np.ndarray, keep_absent: bool = False) -> list[tuple[int, int, int]]:
    """Maximal runs ``(start, stop, value)`` of equal labels (absent runs dropped unless asked)."""
    labels = np.asarray(labels)
    return [
        (s, e, int(labels[s]))
        for s, e in find_runs(labels)
        if keep_absent or labels[s] != ABSENT
    ]


class LabelHistory:
    """Current labels plus the undo and redo stacks of :class:`Edit` commands."""

    def __init__(self, n_frames: int):
        self.labels = np.full(n_frames, ABSENT, dtype=np.int8)
        self.undo_stack: list[Edit] = []
        self.redo_stack: list[Edit] = []

    def do(self, edit: Edit) -> None:
        edit.apply(self.labels)
        self.undo_stack.append(edit)
        # A new action after some undos discards the undone branch, as every editor does;
        # the journal still holds it.
        self.redo_stack.clear()

    def undo(self) -> Edit:
        edit = self.undo_stack.pop()
        edit.revert(self.labels)
        self.redo_stack.append(edit)
        return edit

    def redo(self) -> Edit:
        edit = self.redo_stack.pop()
        edit.apply(self.labels)
        self.undo_stack.append(edit)
        return edit

    def replay(self, op: dict) -> Edit | None:
        """Apply one journal op; raises ValueError if it does not fit the history.

        A ``review`` op (review mode was opened) changes no label: None."""
        kind = op["kind"]
        if kind == "review":
            return None
        if kind in ("undo", "redo"):
            stack = self.undo_stack if kind == "undo" else self.redo_stack
            top = stack[-1].op_id if stack else None
            if op["target"] != top:
                raise ValueError(f"{kind} of op {op['target']} but the {kind} stack's top is {top}")
            return self.undo() if kind == "undo" else self.redo()
        edit = Edit.from_op(op)
        check_runs(edit.runs, self.labels.size)
        self.do(edit)
        return edit
