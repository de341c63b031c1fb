"""The state behind the Annotate tab: cursor, range selection, hold-to-label, undo.

A view turns keys into calls here and redraws on the events; nothing here knows Qt.
``labels_changed(start, stop)`` comes from the labels themselves, so a change made
through any path (this session, an import) reaches the view the same way.
"""

from __future__ import annotations

import numpy as np

from usdemo.annotate.edits import ABSENT, BAD, GOOD
from usdemo.annotate.store import AnnotatorLabels, Event


class AnnotationSession:
    def __init__(self, labels: AnnotatorLabels, cursor: int = 0):
        if labels.n_frames < 1:
            raise ValueError("a recording without frames cannot be annotated")
        self.labels = labels
        self.n_frames = labels.n_frames
        self._cursor = min(max(int(cursor), 0), self.n_frames - 1)
        self._anchor: int | None = None
        self._hold: tuple[int, int, int] | None = None
        self.cursor_changed = Event()
        self.selection_changed = Event()
        self.pending_changed = Event()
        self.labels_changed = labels.on_change

    # -- cursor and selection -------------------------------------------------
    @property
    def cursor(self) -> int:
        return self._cursor

    @property
    def selection(self) -> tuple[int, int] | None:
        """The selected range ``[start, stop)`` including the cursor frame, or None."""
        if self._anchor is None:
            return None
        return min(self._anchor, self._cursor), max(self._anchor, self._cursor) + 1

    def go_to(self, frame: int, extend: bool = False) -> int:
        """Move the cursor (clamped); ``extend`` grows the selection from where it was."""
        frame = min(max(int(frame), 0), self.n_frames - 1)
        had = self.selection
        if extend and self._anchor is None:
            self._anchor = self._cursor
        elif not extend:
            self._anchor = None
        if frame != self._cursor:
            self._cursor = frame
            if self._hold is not None:
                self._extend_hold()
            self.cursor_changed.emit(frame)
        if self.selection != had:
            self.selection_changed.emit(self.selection)
        return frame

    def step(self, delta: int = 1, extend: bool = False) -> int:
        return self.go_to(self._cursor + delta, extend=extend)

    def clear_selection(self) -> None:
        if self._anchor is not None:
            self._anchor = None
            self.selection_changed.emit(None)

    def next_unlabelled(self, start: int | None = None) -> int | None:
        """The first unlabelled frame after ``start`` (default the cursor), wrapping round."""
        start = self._cursor if start is None else int(start)
        absent = np.flatnonzero(self.labels.labels == ABSENT)
        if absent.size == 0:
            return None
        after = absent[absent > start]
        return int(after[0] if after.size else absent[0])

    def jump_to_next_unlabelled(self) -> int | None:
        frame = self.next_unlabelled()
        if frame is not None:
            self.go_to(frame)
        return frame

    # -- labelling --------------------------------------------------------------
    def label(self, value: int, advance: bool = True) -> int | None:
        """Label the selection, or else the cursor frame and step on (the 1 / 0 keys)."""
        sel = self.selection
        if sel is not None:
            op = self.labels.set_range(*sel, value)
            self.clear_selection()
            return op
        op = self.labels.set_range(self._cursor, self._cursor + 1, value)
        if advance:
            self.step(1)
        return op

    def clear(self) -> int | None:
        start, stop = self.selection or (self._cursor, self._cursor + 1)
        op = self.labels.clear_range(start, stop)
        self.clear_selection()
        return op

    def undo(self) -> tuple[int, int] | None:
        span = self.labels.undo()
        if span is not None:
            self.go_to(span[0])
        return span

    def redo(self) -> tuple[int, int] | None:
        span = self.labels.redo()
        if span is not None:
            self.go_to(span[0])
        return span

    # -- hold a key while playing ---------------------------------------------------
    @property
    def pending(self) -> tuple[int, int, int] | None:
        """The run being labelled by a held key, ``(start, stop, value)``, not yet saved."""
        return self._hold

    def begin_hold(self, value: int) -> None:
        """1 or 0 pressed during playback: the frames played until release get it."""
        if value not in (GOOD, BAD):
            raise ValueError(f"label {value!r} is not 1 or 0")
        self._hold = (self._cursor, self._cursor + 1, value)
        self.pending_changed.emit(self._hold)

    def _extend_hold(self) -> None:
        start, stop, value = self._hold
        # Playback only moves forward, but a user may also step back while holding.
        self._hold = (min(start, self._cursor), max(stop, self._cursor + 1), value)
        self.pending_changed.emit(self._hold)

    def end_hold(self, last: int | None = None) -> int | None:
        """Key released: the whole run becomes one saved action (one undo).

        ``last``: the frame the key came up on, when the cursor has moved on since (the
        view waits a moment to tell a release from the keyboard's auto-repeat)."""
        if self._hold is None:
            return None
        start, stop, value = self._hold
        if last is not None:
            stop = max(min(stop, int(last) + 1), start + 1)
        self._hold = None
        self.pending_changed.emit(None)
        return self.labels.set_range(start, stop, value, source="hold")

    def progress(self) -> tuple[int, int]:
        """(labelled frames, total frames)."""
        counts = self.labels.counts()
        return counts["labelled"], counts["total"]
