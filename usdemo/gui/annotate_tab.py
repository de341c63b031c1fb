"""The Annotate tab: label frames 1 / 0 from the keyboard, blind, with pose and force.

A thin view over :class:`usdemo.annotate.AnnotationSession`: keys become calls on it,
its events become redraws. Every label is on disk before the key press returns (the
core fsyncs per action). Blind by default: only your own labels are shown; review
mode shows everyone's, the merged result and the disagreements, and 1 / 0 then record
adjudication decisions in your adjudication journal, apart from your votes.

The frame comes from :class:`FrameCache` (decoded ahead of the cursor in a worker), so
a step only hands an already decoded frame to ``ImageItem.setImage``; the keys are
handled in :mod:`usdemo.gui.annotate_keys`.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
from PySide6.QtCore import QObject, QTimer, Signal
from PySide6.QtWidgets import QFileDialog, QWidget

from usdemo.annotate import ABSENT, AnnotationSession, AnnotatorLabels, LabelStore, RecordingRef, merge_and_save, validate_name
from usdemo.annotate.journal import JournalHeader
from usdemo.errors import RecordingError, UsdemoError
from usdemo.gui.annotate_frames import FrameCache
from usdemo.gui.annotate_keys import KeyHandler
from usdemo.gui.annotate_layout import setup_ui
from usdemo.gui.annotate_player import Player
from usdemo.gui.annotate_review import ReviewData
from usdemo.gui.annotate_study import StudyProgress
from usdemo.gui.annotate_timeline import COLOURS
from usdemo.recording import Recording

REVIEW_POLL_MS = 2000  # how often review mode looks for other people's new labels
BADGES = {1: ("GOOD · 1", COLOURS[1]), 0: ("UNACCEPTABLE · 0", COLOURS[0]), ABSENT: ("not labelled", (150, 150, 150))}


class _Bridge(QObject):
    """Carries the frame cache's worker-thread callbacks into the GUI thread (queued)."""

    frame_ready = Signal(int)
    window_ready = Signal(object)
    failed = Signal(str)


class AnnotateTab(QWidget):
    """Label the frames of the study's recordings; see docs/annotation.md."""

    frame_shown = Signal(int)  # a frame was put on screen
    status = Signal(str)  # a one-line message for the window's status bar

    def __init__(self, study, parent=None, *, annotator: str | None = None, cache_budget_bytes: int | None = None, decoder: str = "process"):
        super().__init__(parent)
        self.study = study
        self.store = LabelStore.for_study(study.root)
        self.progress_index = StudyProgress(study, self.store)
        self._budget = cache_budget_bytes
        self._decoder = decoder
        self.annotator: str | None = None
        self.recording_path: Path | None = None
        self.ref: RecordingRef | None = None
        self.cache: FrameCache | None = None
        self.frame_t = np.zeros(0)
        self._labels = self._adj_labels = None
        self._own: AnnotationSession | None = None
        self._adj: AnnotationSession | None = None
        self.review: ReviewData | None = None
        self.displayed: int | None = None
        self._wanted = 0
        self._direction = 1
        self._prefetch_due = False
        self._bridge = _Bridge(self)
        self._bridge.frame_ready.connect(self._frame_ready)
        self._bridge.window_ready.connect(lambda window: self.plots.set_window(window))
        self._bridge.failed.connect(lambda message: self.say(message, error=True))
        self.player = Player(self)
        self.keys = KeyHandler(self)
        setup_ui(self)
        self._review_timer = QTimer(self)
        self._review_timer.setInterval(REVIEW_POLL_MS)
        self._review_timer.timeout.connect(self._poll_review)
        self.refresh_recordings()
        if annotator:
            self.set_annotator(annotator)
        if self.recording_path is None:
            first = self.progress_index.next_unfinished(self.annotator, None) if self.annotator else None
            recordings = self.study.recordings()
            if first or recordings:
                self.open_recording(first or recordings[0])

    # -- state -------------------------------------------------------------------------
    @property
    def session(self) -> AnnotationSession | None:
        """The session the keys act on: your labels, or your decisions in review mode."""
        return self._adj if self.review is not None else self._own

    @property
    def review_mode(self) -> bool:
        return self.review is not None

    @property
    def labels(self):
        """Your own labels of the open recording (an AnnotatorLabels), or None."""
        return self._labels

    def say(self, text: str, error: bool = False) -> None:
        self.message.setStyleSheet("color: #b00020;" if error else "color: #1b5e20;")
        self.message.setText(text)
        self.status.emit(text)

    # -- who and what --------------------------------------------------------------------
    def set_annotator(self, name: str) -> bool:
        """Say who you are; your labels of the open recording are opened under that name."""
        if not name or name == self.annotator:
            return bool(name)
        try:
            validate_name(name)
        except UsdemoError as exc:
            self.say(str(exc), error=True)
            return False
        self.set_review_mode(False)
        self._close_labels()
        self.annotator = name
        self.name_edit.setText(name)
        if self.ref is not None:
            self._open_labels()
        self.refresh_recordings()
        return True

    def refresh_recordings(self) -> None:
        """List the study's recordings, with your progress on each."""
        self.recording_box.blockSignals(True)
        self.recording_box.clear()
        recordings = self.study.recordings()
        if self.recording_path is not None and self.recording_path not in recordings:
            recordings.append(self.recording_path)
        for path in recordings:
            done = self._progress_of(path)
            text = path.name if done is None else f"{path.name}   ({done[0]}/{done[1]})"
            self.recording_box.addItem(text, str(path))
        if self.recording_path is not None:
            self.recording_box.setCurrentIndex(self.recording_box.findData(str(self.recording_path)))
        self.recording_box.blockSignals(False)
        if not recordings:
            self.say(f"this study has no recordings yet: record one, or put .h5 files in {self.study.recordings_dir} (`usdemo simulate` makes one)")

    def _progress_of(self, path: Path) -> tuple[int, int] | None:
        if path == self.recording_path and self._labels is not None:
            return self._own.progress()
        return self.progress_index.progress(path, self.annotator) if self.annotator else None

    def _recording_chosen(self, index: int) -> None:
        path = self.recording_box.itemData(index)
        if path and not self.open_recording(Path(path)) and self.recording_path is not None:
            self.recording_box.setCurrentIndex(self.recording_box.findData(str(self.recording_path)))
        self.frame_view.setFocus()

    def _open_dialog(self) -> None:
        path, _ = QFileDialog.getOpenFileName(self, "Open a recording", str(self.study.recordings_dir), "usdemo recordings (*.h5)")
        if path:
            self.open_recording(Path(path))

    def open_next_unfinished(self) -> Path | None:
        """Open the next recording (after this one, wrapping) you have not finished."""
        if not self.annotator:
            self.say("type your name first: which recordings are unfinished depends on who you are", error=True)
            return None
        path = self.progress_index.next_unfinished(self.annotator, self.recording_path, live=self._live_progress())
        if path is None:
            self.say(f"{self.annotator} has labelled every frame of every recording in this study")
            return None
        if self.open_recording(path) and self._own is not None:
            first = self._own.next_unlabelled(-1)
            if first is not None:
                self._own.go_to(first)
        self.frame_view.setFocus()
        return path

    def _live_progress(self) -> dict:
        return {self.recording_path: self._own.progress()} if self._own is not None else {}

    def open_recording(self, path) -> bool:
        """Show ``path`` and open your labels of it; False (with a message) if it cannot be."""
        path = Path(path).resolve()
        if path == self.recording_path:
            return True
        try:
            rec = Recording.open(path)
        except UsdemoError as exc:
            self.say(str(exc), error=True)
            return False
        try:
            if rec.n_frames < 1:
                raise RecordingError(f"{path}: has no video frames, so there is nothing to label")
            ref = RecordingRef(str(rec.session_id), int(rec.n_frames), path)
            self.store.folder(ref.session_id)  # refuses a session id that cannot name a folder
            frame_t = rec.stream("video").t_ns.astype(np.float64) * 1e-9
            missing = [what for what, name in (("force", "ft"), ("pose", "imu")) if name not in rec.streams]
        except UsdemoError as exc:
            rec.close()
            self.say(str(exc), error=True)
            return False
        self.close_recording()
        self.recording_path, self.ref, self.frame_t = path, ref, frame_t
        bridge = self._bridge
        self.cache = FrameCache(
            rec, **({"budget_bytes": self._budget} if self._budget else {}), decoder=self._decoder,
            on_frame=bridge.frame_ready.emit, on_window=bridge.window_ready.emit, on_error=bridge.failed.emit,
        )  # fmt: skip
        h, w = rec.frame_shape
        self.image.setImage(np.zeros((h, w, 3), dtype=np.uint8), autoLevels=False)
        self.frame_box.autoRange(padding=0)
        self.plots.reset(float(frame_t[-1] - min(frame_t[0], 0.0)) + 0.05, missing)
        self._wanted, self.displayed = 0, None
        self.cache.request(0, 1)
        self.player.attach(frame_t, lambda: self.session.cursor if self.session else 0, self._play_to, self._ready)
        if self.annotator:
            self._open_labels()
        else:
            self.say("type your name above to start labelling: your labels are kept under it")
        self._show_cursor(self._own.cursor if self._own else 0)
        self.refresh_recordings()
        return True

    def _journal_for(self, role: str) -> AnnotatorLabels:
        """Your labels (or decisions) of this recording: the journal open for writing if it
        exists, else an empty stand-in, so that merely looking at a recording leaves no
        empty journal behind (an empty annotator would count as one who labelled nothing)."""
        path = self.store.journal_path(self.ref.session_id, self.annotator, role)
        if path.exists():
            return self.store.open(self.ref, self.annotator, role)
        header = JournalHeader(self.ref.session_id, self.ref.n_frames, self.annotator, role, self.ref.path.name)
        return AnnotatorLabels(path, header, [])

    def editable_session(self) -> AnnotationSession | None:
        """The session the keys act on, its journal open for writing (created at the first
        label); raises LabelError if another window has it open."""
        session = self.session
        if session is None or session.labels.writable:
            return session
        role = "adjudicator" if self.review is not None else "annotator"
        labels = self.store.open(self.ref, self.annotator, role)
        fresh = self._connect(AnnotationSession(labels, cursor=session.cursor))
        if session.selection is not None:
            start, stop = session.selection
            fresh.go_to(start if session.cursor == stop - 1 else stop - 1)
            fresh.go_to(session.cursor, extend=True)
        if role == "annotator":
            self._labels, self._own = labels, fresh
        else:
            self._adj_labels, self._adj = labels, fresh
            self.review.update(labels.labels)
        return fresh

    def _open_labels(self) -> None:
        try:
            self._labels = self._journal_for("annotator")
        except UsdemoError as exc:
            self._labels = None
            self.say(str(exc), error=True)
            self._set_lanes()
            return
        self._own = self._connect(AnnotationSession(self._labels, cursor=self._wanted))
        self.say(f"{self.annotator} is labelling {self.ref.path.name}; every label is saved as you enter it")
        self._set_lanes()
        self._show_cursor(self._own.cursor)

    def _connect(self, session: AnnotationSession) -> AnnotationSession:
        session.cursor_changed.connect(lambda frame, s=session: s is self.session and self._show_cursor(frame))
        session.selection_changed.connect(lambda sel, s=session: s is self.session and self._selection_changed(sel))
        session.pending_changed.connect(lambda run, s=session: s is self.session and self.timeline.set_pending(run))
        session.labels_changed.connect(lambda start, stop, s=session: self._labels_changed(s))
        return session

    def _close_labels(self) -> None:
        self.keys.release_hold()
        self.player.pause()
        for labels in (self._labels, self._adj_labels):
            if labels is not None:
                labels.close()
        self._labels = self._adj_labels = None
        self._own = self._adj = None
        self.review = None

    def close_recording(self) -> None:
        self.set_review_mode(False)
        self._close_labels()
        self.image.clear()  # it shows a view of the cache's memory
        if self.cache is not None:
            self.cache.close()
        self.cache = None
        self.recording_path = self.ref = None
        self.displayed = None

    def shutdown(self) -> bool:
        """Save a held run, release the journals and stop the worker (window closing)."""
        self._review_timer.stop()
        self.close_recording()
        return True

    # -- the cursor and the frame ---------------------------------------------------------
    def _show_cursor(self, frame: int) -> None:
        if self.ref is None:
            return
        if frame != self._wanted:
            self._direction = 1 if frame > self._wanted else -1
        self._wanted = frame
        if self._put_frame(frame):  # first: the frame is what the user waits for
            # Prefetch once this step is painted: decoding started now would compete
            # with drawing it (for the cores, and for the GIL while a thread decodes).
            if not self._prefetch_due:
                self._prefetch_due = True
                QTimer.singleShot(0, self._prefetch)
        else:
            self.cache.request(frame, self._direction)
        self.timeline.set_cursor(frame)
        self.plots.set_cursor(float(self.frame_t[frame]))
        self._describe(frame)

    def _prefetch(self) -> None:
        self._prefetch_due = False
        if self.cache is not None:
            self.cache.request(self._wanted, self._direction)

    def _put_frame(self, frame: int) -> bool:
        image = self.cache.get_for_display(frame)  # with the chunks decoder: Qt's RGB32 bytes, no copy
        if image is None:
            return False
        self.image.set_frame(image)
        self.displayed = frame
        self.frame_shown.emit(frame)
        return True

    def _frame_ready(self, frame: int) -> None:
        if self.cache is not None and frame == self._wanted and self.displayed != frame:
            self._put_frame(frame)

    def _ready(self, frame: int) -> bool:
        return self.cache is not None and self.cache.has(frame)

    def _play_to(self, frame: int) -> None:
        if self.session is not None:
            self.session.go_to(frame)

    def _plot_dragged(self, t: float) -> None:
        if self.session is not None and self.frame_t.size:
            i = int(np.clip(np.searchsorted(self.frame_t, t), 1, self.frame_t.size - 1))
            nearer = i - 1 if t - self.frame_t[i - 1] < self.frame_t[i] - t else i
            self.session.go_to(nearer)

    def _describe(self, frame: int) -> None:
        n = self.ref.n_frames
        self.frame_info.setText(f"<b>frame {frame}</b> / {n - 1} &nbsp;·&nbsp; {self.frame_t[frame]:.2f} s &nbsp;&nbsp;")
        if self._labels is None:
            value, who = ABSENT, ""
        elif self.review is not None:
            value = int(self._adj_labels.labels[frame])
            who = "your decision: "
        else:
            value, who = int(self._labels.labels[frame]), ""
        text, colour = BADGES[value]
        if self.review is not None and value == ABSENT:
            text = "not decided"
        self.badge.setText(f"{who}{text}")
        if self.badge.property("colour") != colour:
            # A style sheet is re-parsed on every set: only when the colour changes.
            self.badge.setProperty("colour", colour)
            self.badge.setStyleSheet(
                "QLabel { background: rgb(%d,%d,%d); color: white; font-weight: bold; padding: 3px 10px; border-radius: 4px; }" % colour
            )
        detail = ""
        if self.review is not None and self.review.names:
            said = " · ".join(f"{name} {'–' if v < 0 else v}" for name, v in zip(self.review.names, self.review.matrix[frame]))
            merged = int(self.review.merged_labels[frame])
            detail = f"votes: {said}   merged: {'undecided' if merged < 0 else merged} ({self.review.result.source[frame]})"
        self.detail.setText(detail)

    def _selection_changed(self, selection) -> None:
        self.timeline.set_selection(selection)
        if selection is not None:
            start, stop = selection
            self.detail.setText(f"selected frames {start}–{stop - 1} ({stop - start}): press 1 or 0 to label them all")
        elif self.ref is not None:
            self._describe(self._wanted)

    def _select_run(self, start: int, stop: int) -> None:
        if self.session is not None:
            self.session.go_to(start)
            if stop - 1 > start:
                self.session.go_to(stop - 1, extend=True)
        self.frame_view.setFocus()

    def _speed_changed(self, speed: float) -> None:
        index = self.speed_box.findData(speed)
        if index >= 0 and index != self.speed_box.currentIndex():
            self.speed_box.blockSignals(True)
            self.speed_box.setCurrentIndex(index)
            self.speed_box.blockSignals(False)

    # -- labels and the timeline -------------------------------------------------------------
    def _labels_changed(self, session: AnnotationSession) -> None:
        if session is self._adj and self.review is not None:
            self.review.update(self._adj_labels.labels)
            self.review_panel.show_data(self.review)
        elif session is self._own and self.review is not None:
            self.review.reload()
        self._set_lanes()
        if self.ref is not None:
            self._describe(self._wanted)
        if session is self._own:
            index = self.recording_box.findData(str(self.recording_path))
            done, total = self._own.progress()
            self.recording_box.setItemText(index, f"{self.recording_path.name}   ({done}/{total})")

    def _set_lanes(self) -> None:
        if self.review is not None:
            lanes = [(f"{name} (you)" if name == self.annotator else name, self.review.matrix[:, k], False) for k, name in enumerate(self.review.names)]
            lanes.append((f"decisions: {self.annotator}", self._adj_labels.labels, False))
            lanes.append(("merged", self.review.merged_labels, True))
            self.timeline.set_lanes(lanes, pending_lane=len(lanes) - 2)
        elif self._labels is not None:
            self.timeline.set_lanes([(f"{self.annotator} (you)", self._labels.labels, False)])
        else:
            self.timeline.set_lanes([("", np.full(self.ref.n_frames if self.ref else 0, ABSENT), False)])
        self._update_progress()

    def _update_progress(self) -> None:
        if self._own is None:
            self.progress.setRange(0, 1)
            self.progress.setValue(0)
            self.progress.setFormat("not labelling: type your name above")
            return
        done, total = self._own.progress()
        if self.review is not None:
            todo = self.review.to_adjudicate
            decided = int(np.count_nonzero(todo & self.review.decided()))
            self.progress.setRange(0, max(int(todo.sum()), 1))
            self.progress.setValue(decided)
            self.progress.setFormat(f"decided {decided} of {int(todo.sum())} frames to adjudicate · your labels {done} / {total}")
        else:
            self.progress.setRange(0, total)
            self.progress.setValue(done)
            self.progress.setFormat(f"labelled {done} / {total} ({100 * done / max(total, 1):.0f}%)")

    # -- review mode --------------------------------------------------------------------------
    def set_review_mode(self, on: bool) -> bool:
        """Show everyone's labels and the disagreements (1 / 0 then adjudicate), or go blind again."""
        on = bool(on)
        if on == self.review_mode:
            self._sync_review_box()
            return True
        if on:
            if self._own is None:
                self.say("open a recording and type your name before reviewing", error=True)
                self._sync_review_box()
                return False
            try:
                if self._adj_labels is None:
                    self._adj_labels = self._journal_for("adjudicator")
                    self._adj = self._connect(AnnotationSession(self._adj_labels, cursor=self._own.cursor))
                review = ReviewData(self.store, self.ref, self.annotator)
                review.update(self._adj_labels.labels)
                review.reload()
            except UsdemoError as exc:
                self.say(str(exc), error=True)
                self._sync_review_box()
                return False
            self.keys.release_hold()
            self._adj.go_to(self._own.cursor)
            self.review = review
            self.review_panel.show_data(review)
            self.review_panel.show()
            width = max(self.sides.width(), 900)
            self.sides.setSizes([width - min(520, width // 3), min(520, width // 3)])
            self._review_timer.start()
            done, total = self._own.progress()
            blind = "" if done == total else f" (you labelled {done} of {total} frames; what you label from now on is not blind)"
            self.say(f"review mode: everyone's labels are shown; 1 / 0 record your decisions as adjudicator{blind}")
        else:
            self.keys.release_hold()
            self._review_timer.stop()
            cursor = self._adj.cursor if self._adj is not None else None
            self.review = None
            self.review_panel.hide()
            if self._own is not None and cursor is not None:
                self._own.go_to(cursor)
            if self._own is not None:
                self.say("blind mode: only your own labels are shown")
        self._sync_review_box()
        if self.ref is not None:
            self._set_lanes()
            self._show_cursor(self.session.cursor if self.session else self._wanted)
        return True

    def _sync_review_box(self) -> None:
        self.review_box.blockSignals(True)
        self.review_box.setChecked(self.review_mode)
        self.review_box.blockSignals(False)

    def _poll_review(self) -> None:
        if self.review is not None:
            try:
                changed = self.review.reload()
            except UsdemoError as exc:
                self.say(str(exc), error=True)
                return
            if changed:
                self.review_panel.show_data(self.review)
                self._set_lanes()

    def jump_to_next_open(self) -> int | None:
        """U: the next unlabelled frame, or in review mode the next open disagreement."""
        session = self.session
        if session is None:
            return None
        if self.review is not None:
            frame = self.review.next_open(session.cursor)
            if frame is None:
                self.say("every disagreement is decided: Save merged labels writes the result")
            else:
                session.go_to(frame)
            return frame
        frame = session.jump_to_next_unlabelled()
        if frame is None:
            self.say("every frame is labelled: Next unfinished opens the next recording")
        return frame

    def save_merged(self) -> bool:
        """Merge everyone's labels and your decisions and write merged.csv / merged.json."""
        if self.ref is None:
            return False
        try:
            saved = merge_and_save([(self.ref, self.store)])[0]
        except UsdemoError as exc:
            self.say(str(exc), error=True)
            return False
        counts = saved.result.counts()
        self.say(f"wrote {saved.csv_path}: {counts['good']} good, {counts['bad']} unacceptable, {counts['undecided']} undecided")
        return True

    # -- Qt ------------------------------------------------------------------------------
    def keyPressEvent(self, event) -> None:
        if not self.keys.handle(event, pressed=True):
            super().keyPressEvent(event)

    def keyReleaseEvent(self, event) -> None:
        if not self.keys.handle(event, pressed=False):
            super().keyReleaseEvent(event)

    def showEvent(self, event) -> None:
        super().showEvent(event)
        self.refresh_recordings()
        if self.session is not None:
            self.frame_view.setFocus()

    def hideEvent(self, event) -> None:
        # A key released while the tab is hidden never reaches it: save the held run now.
        self.keys.release_hold()
        self.player.pause()
        super().hideEvent(event)
