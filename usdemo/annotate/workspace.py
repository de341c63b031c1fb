"""What the Annotate tab decides, without Qt: who labels which recording, blind or in review.

An :class:`AnnotationWorkspace` holds the open recording's reference and frame times,
the annotator, their labels and (in review mode) their adjudication decisions, each
behind an :class:`~usdemo.annotate.session.AnnotationSession`. It decides which journal
the keys edit (your votes, or your decisions while reviewing), opens a journal for
writing only at the first label (merely looking leaves no empty journal behind), finds
the next unfinished recording and the next open disagreement, and saves the merged
labels. Every refusal is a :class:`~usdemo.errors.UsdemoError` whose one line the view
shows; every sentence a user reads about the outcome is returned from here.

The view connects to each new session through :attr:`session_opened` and draws; it owns
only the frame cache and the widgets.

Roles come from the study's roster (:mod:`usdemo.annotate.roster`) when it has one: only
names on it can label, an annotator votes, an adjudicator only decides, and review mode
opens for the adjudicator or for an annotator who has labelled every frame, once they
confirmed that it ends their blind labelling (their votes are closed from then on, and
the journal records who opened review and when). A study without a roster works as
before: any valid name labels, and review ends blindness after a confirmation.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from usdemo.annotate.journal import JournalHeader
from usdemo.annotate.merged import merge_and_save
from usdemo.annotate.progress import StudyProgress
from usdemo.annotate.review import ReviewData
from usdemo.annotate.roster import ADJUDICATOR, ANNOTATOR, RosterError
from usdemo.annotate.session import AnnotationSession
from usdemo.annotate.store import AnnotatorLabels, Event, LabelStore, RecordingRef, validate_name
from usdemo.errors import RecordingError, UsdemoError


@dataclass
class CheckedRecording:
    """A recording that can be labelled, opened but not yet shown."""

    path: Path
    recording: object  # usdemo.recording.Recording, open
    ref: RecordingRef
    frame_t: np.ndarray  # seconds
    missing: list[str]  # "force" / "pose" when the recording lacks that stream
    markers: list[tuple[float, str]]  # (s, text) of the markers set while recording


def check_recording(path, store: LabelStore) -> CheckedRecording:
    """Open ``path`` and check it can be labelled; raises UsdemoError saying why not."""
    from usdemo.recording import Recording

    path = Path(path).resolve()
    rec = Recording.open(path)
    try:
        if rec.n_frames < 1:
            raise RecordingError(f"{path}: has no video frames, so there is nothing to label")
        ref = RecordingRef(str(rec.session_id), int(rec.n_frames), path)
        store.folder(ref.session_id)  # refuses a session id that cannot name a folder
        frame_t = rec.stream("video").t_ns.astype(np.float64) * 1e-9
        # A stream declared but never written (a video-only import) is as missing as one not declared.
        missing = [what for what, name in (("force", "ft"), ("pose", "imu"))
                   if name not in rec.streams or len(rec.stream(name)) == 0]
        markers = [(e.t_ns * 1e-9, e.detail) for e in rec.events if e.kind == "marker"]
    except UsdemoError:
        rec.close()
        raise
    return CheckedRecording(path, rec, ref, frame_t, missing, markers)


class AnnotationWorkspace:
    """The annotator, the open recording, their journals and the review switch."""

    def __init__(self, study, store: LabelStore | None = None):
        self.study = study
        self.store = store or LabelStore.for_study(study.root)
        self.progress_index = StudyProgress(study, self.store)
        self.roster = study.roster()  # None: a study made before rosters (anyone labels)
        self.annotator: str | None = None
        self.role: str | None = None  # ANNOTATOR or ADJUDICATOR (always ANNOTATOR without a roster)
        self.markers: list[tuple[float, str]] = []
        self.recording_path: Path | None = None
        self.ref: RecordingRef | None = None
        self.frame_t = np.zeros(0)
        self.labels: AnnotatorLabels | None = None  # your votes
        self.decisions: AnnotatorLabels | None = None  # your adjudication decisions
        self.own: AnnotationSession | None = None
        self.adjudication: AnnotationSession | None = None
        self.review: ReviewData | None = None
        self.session_opened = Event()  # (session): a view connects its redraws

    # -- state -------------------------------------------------------------------------
    @property
    def session(self) -> AnnotationSession | None:
        """The session the keys act on: your labels, or your decisions in review mode."""
        return self.adjudication if self.review is not None else self.own

    @property
    def review_mode(self) -> bool:
        return self.review is not None

    def _new_session(self, labels: AnnotatorLabels, cursor: int) -> AnnotationSession:
        session = AnnotationSession(labels, cursor=cursor)
        self.session_opened.emit(session)
        return session

    # -- who and what ------------------------------------------------------------------
    def set_annotator(self, name: str, cursor: int = 0) -> str | None:
        """Say who labels; their labels of the open recording are opened under that name.

        Returns the sentence to show once the labels are open (None when no recording is).
        """
        validate_name(name)
        role = self.roster.check(name) if self.roster is not None else ANNOTATOR
        self.clear_annotator()
        self.annotator, self.role = name, role
        return self.open_labels(cursor) if self.ref is not None else None

    def clear_annotator(self) -> None:
        """Nobody is labelling (a refused name, or a new one being typed): keys do nothing."""
        self.stop_review()
        self.close_labels()
        self.annotator = self.role = None

    def set_roster(self, roster) -> None:
        """The study's roster changed (saved by the caller); the current name must stay on it."""
        self.roster = roster
        if self.annotator is not None and roster.role_of(self.annotator) != self.role:
            self.clear_annotator()

    def add_to_roster(self, name: str, role: str = ANNOTATOR) -> str:
        """Add ``name`` in ``role`` and save the roster; a study without one gets one, holding
        everyone who has labelled it so far as annotators. The sentence to show."""
        from usdemo.annotate.roster import Roster

        roster = self.roster
        made = roster is None
        if made:
            voters = sorted({p.stem for p in self.store.root.glob("*/*.jsonl")})
            roster = Roster(annotators=voters)  # a voter cannot become the adjudicator
        else:
            roster = Roster(list(roster.annotators), list(roster.adjudicators))
        roster.add(name, role)
        self.study.save_roster(roster)
        self.set_roster(roster)
        said = f"{name} is on the roster as {role}"
        return said + (f"; the study's roster now lists {', '.join(roster.names)}" if made else "")

    @property
    def is_adjudicator(self) -> bool:
        return self.role == ADJUDICATOR

    def marker_after(self, frame: int) -> int | None:
        """The frame of the first marker after ``frame`` (wrapping round), or None if there is none."""
        if not self.markers or self.frame_t.size == 0:
            return None
        frames = sorted({min(int(np.searchsorted(self.frame_t, t)), self.frame_t.size - 1) for t, _ in self.markers})
        later = [f for f in frames if f > frame]
        return later[0] if later else frames[0]

    def set_recording(self, checked: CheckedRecording) -> None:
        """Make a checked recording the open one (the previous one must be closed)."""
        self.recording_path, self.ref, self.frame_t = checked.path, checked.ref, checked.frame_t
        self.markers = list(checked.markers)

    def progress_of(self, path: Path) -> tuple[int, int] | None:
        """(labelled, frames) of ``path`` by the annotator, live for the open recording."""
        if path == self.recording_path and self.labels is not None:
            return self.own.progress()
        return self.progress_index.progress(path, self.annotator) if self.annotator else None

    def next_unfinished(self) -> Path | None:
        """The next recording (after the open one, wrapping) the annotator has not finished."""
        if not self.annotator:
            raise UsdemoError("type your name first: which recordings are unfinished depends on who you are")
        live = {self.recording_path: self.own.progress()} if self.own is not None else {}
        return self.progress_index.next_unfinished(self.annotator, self.recording_path, live=live)

    def first_recording(self) -> Path | None:
        """The recording to open first: the annotator's first unfinished one, else the first."""
        first = self.progress_index.next_unfinished(self.annotator, None) if self.annotator else None
        recordings = self.study.recordings()
        return first or (recordings[0] if recordings else None)

    # -- journals ----------------------------------------------------------------------
    def journal_for(self, role: str) -> AnnotatorLabels:
        """Your labels (or decisions) of this recording: the journal open for writing if it
        exists, else an empty stand-in, so that merely looking at a recording leaves no
        empty journal behind (an empty annotator would count as one who labelled nothing)."""
        path = self.store.journal_path(self.ref.session_id, self.annotator, role)
        if path.exists():
            return self.store.open(self.ref, self.annotator, role)
        header = JournalHeader(self.ref.session_id, self.ref.n_frames, self.annotator, role, self.ref.path.name)
        return AnnotatorLabels(path, header, [])

    def open_labels(self, cursor: int = 0) -> str:
        """Open the annotator's labels of the open recording; the sentence to show."""
        try:
            self.labels = self.journal_for("annotator")
        except UsdemoError:
            self.labels = None
            raise
        self.own = self._new_session(self.labels, cursor)
        read_only = None if self.labels.writable else self.study.read_only()
        if read_only is not None:  # never "every label is saved" where none can be
            return f"{self.annotator} can look at {self.ref.path.name}, but labels cannot be saved: {read_only}"
        return f"{self.annotator} is labelling {self.ref.path.name}; every label is saved as you enter it"

    def editable_session(self) -> AnnotationSession | None:
        """The session the keys act on, its journal open for writing (created at the first
        label); raises LabelError if another window has it open."""
        session = self.session
        if session is None:
            return None
        self._check_may_edit()
        if session.labels.writable:
            return session
        role = "adjudicator" if self.review is not None else "annotator"
        labels = self.store.open(self.ref, self.annotator, role)
        fresh = self._new_session(labels, session.cursor)
        if session.selection is not None:
            start, stop = session.selection
            fresh.go_to(start if session.cursor == stop - 1 else stop - 1)
            fresh.go_to(session.cursor, extend=True)
        if role == "annotator":
            self.labels, self.own = labels, fresh
        else:
            self.decisions, self.adjudication = labels, fresh
            self.review.update(labels.labels)
        return fresh

    def _check_may_edit(self) -> None:
        """RosterError unless the keys may change the session they act on."""
        if self.roster is None:
            return
        if self.review is None and self.is_adjudicator:
            raise RosterError(f"{self.annotator} is this study's adjudicator and does not vote: review mode shows what to decide")
        if self.review is not None and not self.is_adjudicator:
            raise RosterError("only the study's adjudicator decides disagreements; you can look, and switch review mode off")
        if self.review is None and self.labels is not None and self.labels.reviews:
            raise RosterError(
                f"you opened review mode on this recording ({self.labels.reviews[0]['t']}): "
                "your votes are closed now, so that every vote in the merge stayed blind"
            )

    def close_labels(self) -> None:
        for labels in (self.labels, self.decisions):
            if labels is not None:
                labels.close()
        self.labels = self.decisions = None
        self.own = self.adjudication = None
        self.review = None

    def close(self) -> None:
        """Release the journals and forget the recording."""
        self.stop_review()
        self.close_labels()
        self.recording_path = self.ref = None
        self.markers = []

    # -- review ------------------------------------------------------------------------
    def review_question(self) -> str | None:
        """What the reviewer must confirm before review opens (None: nothing to confirm).

        Raises RosterError when this person may not open review at all."""
        if self.own is None:
            raise UsdemoError("open a recording and pick your name before reviewing")
        if self.is_adjudicator:
            return None
        done, total = self.own.progress()
        if self.roster is not None and done < total:
            raise RosterError(
                f"review mode is for the adjudicator, or for an annotator who has labelled every frame "
                f"(you: {done} of {total}); finish labelling first"
            )
        if self.labels is not None and self.labels.reviews:
            return None  # confirmed before: blind labelling of this recording is over already
        if self.roster is not None:
            return ("Review mode shows everyone's labels of this recording. It ends your blind labelling: "
                    "your votes on it are closed from then on. Open review mode?")
        return (f"Review mode shows everyone's labels of this recording. It ends your blind labelling: you labelled "
                f"{done} of {total} frames, and what you label after seeing the others is no longer blind. Open review mode?")

    def start_review(self) -> str:
        """Show everyone's labels; 1 / 0 then record decisions. The sentence to show.

        The caller has had :meth:`review_question` confirmed; the opening is recorded in
        the reviewer's journal (their votes if they voted, else their decisions)."""
        self.review_question()
        if self.decisions is None:
            self.decisions = self.journal_for("adjudicator")
            self.adjudication = self._new_session(self.decisions, self.own.cursor)
        self._note_review()
        review = ReviewData(self.store, self.ref, self.annotator)
        review.update(self.decisions.labels)
        review.reload()
        self.adjudication.go_to(self.own.cursor)
        self.review = review
        done, total = self.own.progress()
        if self.roster is not None and not self.is_adjudicator:
            return "review mode: everyone's labels are shown; the adjudicator decides the disagreements"
        blind = "" if done == total or self.is_adjudicator else f" (you labelled {done} of {total} frames; what you label from now on is not blind)"
        return f"review mode: everyone's labels are shown; 1 / 0 record your decisions as adjudicator{blind}"

    def _note_review(self) -> None:
        voted = self.labels is not None and self.labels.counts()["labelled"] > 0 and not self.is_adjudicator
        if voted and not self.labels.writable:
            self.labels = self.store.open(self.ref, self.annotator, ANNOTATOR)
            self.own = self._new_session(self.labels, self.own.cursor)
        elif not voted and not self.decisions.writable:
            self.decisions = self.store.open(self.ref, self.annotator, ADJUDICATOR)
            self.adjudication = self._new_session(self.decisions, self.adjudication.cursor)
        (self.labels if voted else self.decisions).note_review()

    def stop_review(self) -> str | None:
        """Back to blind labelling at the frame the review was on; the sentence to show."""
        if self.review is None:
            return None
        cursor = self.adjudication.cursor if self.adjudication is not None else None
        self.review = None
        if self.own is None:
            return None
        if cursor is not None:
            self.own.go_to(cursor)
        return "blind mode: only your own labels are shown"

    def labels_changed(self, session: AnnotationSession) -> bool:
        """A session's labels changed: keep the review current. True if the review changed."""
        if self.review is None:
            return False
        if session is self.adjudication:
            self.review.update(self.decisions.labels)
            return True
        if session is self.own:
            self.review.reload()
        return False

    def next_open(self) -> tuple[int | None, str]:
        """U: the next unlabelled frame, or in review the next open disagreement, and what
        to say when there is none (the cursor is moved there)."""
        session = self.session
        if session is None:
            return None, ""
        if self.review is not None:
            frame = self.review.next_open(session.cursor)
            if frame is None:
                return None, "every disagreement is decided: Save merged labels writes the result"
            session.go_to(frame)
            return frame, ""
        frame = session.jump_to_next_unlabelled()
        if frame is None:
            return None, "every frame is labelled: Next unfinished opens the next recording"
        return frame, ""

    def save_merged(self) -> str:
        """Merge everyone's labels and the decisions, write merged.csv / merged.json; what was written."""
        saved = merge_and_save([(self.ref, self.store)])[0]
        counts = saved.result.counts()
        return f"wrote {saved.csv_path}: {counts['good']} good, {counts['bad']} unacceptable, {counts['undecided']} undecided"
