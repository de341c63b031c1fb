"""How far one annotator has got with each recording of a study (no Qt).

The Annotate tab lists every recording with your progress and opens the next one you
have not finished. Recordings are opened once to learn their session id and frame
count, and journals re-read only when they change, so refreshing the list of a study
costs a few ``stat`` calls.
"""

from __future__ import annotations

import warnings
from pathlib import Path

from usdemo.annotate.journal import JournalWarning
from usdemo.annotate.store import LabelStore, RecordingRef
from usdemo.errors import UsdemoError


class StudyProgress:
    def __init__(self, study, store: LabelStore):
        self.study = study
        self.store = store
        self._refs: dict[Path, tuple[int, RecordingRef | None]] = {}
        self._counts: dict[tuple[Path, str], tuple[tuple[int, int], tuple[int, int]]] = {}

    def ref(self, path: Path) -> RecordingRef | None:
        """Session id and frame count of a recording, or None if it cannot be read."""
        path = Path(path)
        try:
            stamp = path.stat().st_mtime_ns
        except OSError:
            return None
        known = self._refs.get(path)
        if known is None or known[0] != stamp:
            try:
                ref = RecordingRef.from_recording(path)
            except UsdemoError:
                ref = None  # the list shows it without progress; opening it says what is wrong
            self._refs[path] = (stamp, ref)
        return self._refs[path][1]

    def progress(self, path: Path, name: str) -> tuple[int, int] | None:
        """(frames ``name`` labelled, frames) of the recording, or None if unreadable."""
        ref = self.ref(path)
        if ref is None:
            return None
        journal = self.store.journal_path(ref.session_id, name)
        try:
            st = journal.stat()
        except OSError:
            return 0, ref.n_frames
        key, stamp = (Path(path), name), (st.st_size, st.st_mtime_ns)
        cached = self._counts.get(key)
        if cached is None or cached[0] != stamp:
            try:
                with warnings.catch_warnings():
                    # A torn last line (a writer mid-line, or a crash) only delays one label here.
                    warnings.simplefilter("ignore", JournalWarning)
                    counts = self.store.read(ref, name).counts()
            except UsdemoError:
                return None
            cached = (stamp, (counts["labelled"], counts["total"]))
            self._counts[key] = cached
        return cached[1]

    def next_unfinished(self, name: str, current: Path | None, live: dict | None = None) -> Path | None:
        """The first recording after ``current`` (in study order, wrapping round) that
        ``name`` has not labelled completely; ``live`` overrides progress per path."""
        live = live or {}
        recordings = self.study.recordings()
        if current is not None and current in recordings:
            k = recordings.index(current)
            recordings = recordings[k + 1:] + recordings[: k + 1]
        for path in recordings:
            done = live.get(path) or self.progress(path, name)
            if done is not None and done[0] < done[1]:
                return path
        return None
