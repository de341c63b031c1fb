"""The Annotate tab: label frames 1 / 0 from the keyboard, blind, with pose and force.

A thin view over :class:`usdemo.annotate.workspace.AnnotationWorkspace` (who labels
which recording, blind or in review) and its :class:`usdemo.annotate.AnnotationSession`:
keys become calls on them, their events become redraws. Every label is on disk before the key press returns (the
core fsyncs per action). Blind by default: only your own labels are shown; review
mode shows everyone's, the merged result and the disagreements, and 1 / 0 then record
adjudication decisions in your adjudication journal, apart from your votes.

The frame comes from :class:`FrameCache` (decoded ahead of the cursor in a worker), so
a step only hands an already decoded frame to ``ImageItem.setImage``; the keys are
handled in :mod:`usdemo.gui.annotate.keys`.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
from PySide6.QtCore import QObject, QTimer, Signal
from PySide6.QtWidgets import QFileDialog, QMessageBox, QWidget

from usdemo.annotate import ABSENT, AnnotationSession
from usdemo.annotate.review import PLAIN_SOURCE
from usdemo.annotate.workspace import AnnotationWorkspace, check_recording
from usdemo.errors import UsdemoError, describe
from usdemo.gui.annotate.keys import KeyHandler
from usdemo.gui.annotate.layout import setup_ui
from usdemo.gui.annotate.people import PeopleMixin
from usdemo.gui.annotate.player import Player
from usdemo.gui.annotate.timeline import COLOURS
from usdemo.recording.frame_cache import FrameCache

REVIEW_POLL_MS = 2000  # how often review mode looks for other people's new labels
BADGES = {1: ("GOOD · 1", COLOURS[1]), 0: ("UNACCEPTABLE · 0", COLOURS[0]), ABSENT: ("not labelled", (150, 150, 150))}


def percent_done(done: int, total: int) -> int:
    """Whole percent, rounded down: 100 only when every frame is done (696 of 697 is 99, not 100)."""
    return 100 * done // total if total else 0


class _Bridge(QObject):
    """Carries the frame cache's worker-thread callbacks into the GUI thread (queued)."""

    frame_ready = Signal(int)
    window_ready = Signal(object)
    failed = Signal(str)


class AnnotateTab(PeopleMixin, QWidget):
    """Label the frames of the study's recordings; see docs/annotation.md."""

    frame_shown = Signal(int)  # a frame was put on screen
    message = Signal(str, str)  # (level, text): a one-line message for the window's status bar
    study_written = Signal(str, str)  # (kind, path): this tab wrote into the study (the window's StudyHub)

    def __init__(self, study, parent=None, *, annotator: str | None = None, cache_budget_bytes: int | None = None, decoder: str = "h5py-process"):
        super().__init__(parent)
        self.study = study
        self._new_workspace(study)
        self._budget = cache_budget_bytes
        self._decoder = decoder
        self.cache: FrameCache | None = None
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
        self.image.on_painted = self._painted
        self._review_timer = QTimer(self)
        self._review_timer.setInterval(REVIEW_POLL_MS)
        self._review_timer.timeout.connect(self._poll_review)
        # How a question is put to the user (review mode ends blind labelling); a test answers it.
        self.ask = lambda question: QMessageBox.question(self, "Review mode", question) == QMessageBox.StandardButton.Yes
        self._start(annotator)

    def _new_workspace(self, study) -> None:
        self.workspace = AnnotationWorkspace(study)
        self.workspace.session_opened.connect(self._connect)
        self.store = self.workspace.store

    def _start(self, annotator: str | None) -> None:
        self._fill_names()
        self.refresh_recordings()
        if annotator:
            self.set_annotator(annotator)
        if self.recording_path is None:
            first = self.workspace.first_recording()
            if first is not None:
                self.open_recording(first)
        if self.workspace.roster is None and self.annotator is None and self.ref is not None:
            self.say("this study has no roster of annotators yet: type your name, or press Add… to make the roster "
                     "(then names are picked from a list, and an adjudicator who does not vote can be named)")

    def set_study(self, study) -> None:
        """Show another study's recordings, as a fresh tab would (nobody is labelling yet)."""
        self.shutdown()
        self.study = study
        self._new_workspace(study)
        self.name_edit.clear()
        self._wanted = 0
        self._start(None)

    def study_changed(self, change) -> None:
        """The study folder changed (usdemo.gui.study_hub): new recordings are listed (the newest opened
        when none is), others' labels reach review mode now rather than at its next poll."""
        if "recordings" in change:
            if change.added:
                self.recording_added(str(change.added[-1]))
            else:
                self.refresh_recordings()
        if change.any("labels", "merges"):
            self._poll_review()

    def recording_added(self, path: str) -> None:
        """A recording was just saved into the study: offer it for labelling at once (and
        show it, first frame and all, when no other recording is open)."""
        self.refresh_recordings()
        if self.recording_path is None:
            self.open_recording(path)

    # -- state (the workspace's) -----------------------------------------------------------
    @property
    def session(self) -> AnnotationSession | None:
        """The session the keys act on: your labels, or your decisions in review mode."""
        return self.workspace.session

    @property
    def review_mode(self) -> bool:
        return self.workspace.review_mode

    @property
    def labels(self):
        """Your own labels of the open recording (an AnnotatorLabels), or None."""
        return self.workspace.labels

    @property
    def annotator(self) -> str | None:
        return self.workspace.annotator

    @property
    def recording_path(self) -> Path | None:
        return self.workspace.recording_path

    @property
    def ref(self):
        return self.workspace.ref

    @property
    def frame_t(self) -> np.ndarray:
        return self.workspace.frame_t

    @property
    def review(self):
        return self.workspace.review

    @property
    def _own(self) -> AnnotationSession | None:
        return self.workspace.own

    @property
    def _adj(self) -> AnnotationSession | None:
        return self.workspace.adjudication

    @property
    def _adj_labels(self):
        return self.workspace.decisions

    def say(self, text: str, error: bool = False) -> None:
        self.message_label.setStyleSheet("color: #b00020;" if error else "color: #1b5e20;")
        self.message_label.setText(text)
        self.message.emit("error" if error else "info", text)

    # -- who and what: usdemo.gui.annotate.people ------------------------------------------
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
        elif self.message_label.text().startswith("this study has no recordings yet"):
            self.say("")

    def _progress_of(self, path: Path) -> tuple[int, int] | None:
        return self.workspace.progress_of(path)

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
        try:
            path = self.workspace.next_unfinished()
        except UsdemoError as exc:
            self.say(str(exc), error=True)
            return None
        if path is None:
            self.say(f"{self.annotator} has labelled every frame of every recording in this study")
            return None
        if self.open_recording(path) and self._own is not None:
            first = self._own.next_unlabelled(-1)
            if first is not None:
                self._own.go_to(first)
        self.frame_view.setFocus()
        return path

    def open_recording(self, path) -> bool:
        """Show ``path`` and open your labels of it; False (with a message) if it cannot be."""
        path = Path(path).resolve()
        if path == self.recording_path:
            return True
        try:
            checked = check_recording(path, self.store)
        except UsdemoError as exc:
            self.say(str(exc), error=True)
            return False
        self.close_recording()
        self.workspace.set_recording(checked)
        rec, frame_t, missing = checked.recording, checked.frame_t, checked.missing
        bridge = self._bridge
        self.cache = FrameCache(
            rec, **({"budget_bytes": self._budget} if self._budget else {}), decoder=self._decoder,
            on_frame=bridge.frame_ready.emit, on_window=bridge.window_ready.emit, on_error=bridge.failed.emit,
            prefetch_after_shown=True,  # the image item says when a frame is painted
        )  # fmt: skip
        h, w = rec.frame_shape
        self.image.setImage(np.zeros((h, w, 3), dtype=np.uint8), autoLevels=False)
        self.frame_box.autoRange(padding=0)
        self.plots.reset(float(frame_t[-1] - min(frame_t[0], 0.0)) + 0.05, missing)
        self.plots.set_markers(checked.markers)
        self.timeline.set_markers([int(np.clip(np.searchsorted(frame_t, t), 0, frame_t.size - 1)) for t, _ in checked.markers])
        self._wanted, self.displayed = 0, None
        self.cache.request(0, 1)
        self.player.attach(frame_t, lambda: self.session.cursor if self.session else 0, self._play_to, self._ready)
        if self.annotator:
            self._open_labels()
        else:
            self.say("pick your name above to start labelling: your labels are kept under it")
        self._show_cursor(self._own.cursor if self._own else 0)
        self.refresh_recordings()
        return True

    def editable_session(self) -> AnnotationSession | None:
        """The session the keys act on, its journal open for writing (created at the first
        label); raises LabelError if another window has it open."""
        return self.workspace.editable_session()

    def _open_labels(self) -> None:
        try:
            said = self.workspace.open_labels(cursor=self._wanted)
        except UsdemoError as exc:
            self.say(str(exc), error=True)
            self._set_lanes()
            return
        self.say(said)
        self._set_lanes()
        self._show_cursor(self._own.cursor)

    def _connect(self, session: AnnotationSession) -> None:
        session.cursor_changed.connect(lambda frame, s=session: s is self.session and self._show_cursor(frame))
        session.selection_changed.connect(lambda sel, s=session: s is self.session and self._selection_changed(sel))
        session.pending_changed.connect(lambda run, s=session: s is self.session and self.timeline.set_pending(run))
        session.labels_changed.connect(lambda start, stop, s=session: self._labels_changed(s))

    def close_recording(self) -> None:
        self.set_review_mode(False)
        self.keys.release_hold()
        self.player.pause()
        self.workspace.close()
        self.image.clear()  # it shows a view of the cache's memory
        if self.cache is not None:
            self.cache.close()
        self.cache = None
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

    def _painted(self) -> None:
        if self.cache is not None and self.displayed is not None:
            self.cache.shown(self.displayed)  # decoding ahead may go on now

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
        n = self.ref.n_frames  # people count frames from 1; files and the core from 0
        self.frame_number.setText(f"frame {frame + 1}")
        self.frame_time.setText(f"/ {n}  ·  {self.frame_t[frame]:.2f} s")
        if self.labels is None:
            value, who = ABSENT, ""
        elif self.review is not None:
            value = int(self._adj_labels.labels[frame])
            who = "your decision: "
        else:
            value, who = int(self.labels.labels[frame]), ""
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
            source = str(self.review.result.source[frame])
            why = PLAIN_SOURCE.get(source, source)
            if source in ("adjudicated", "adjudicators-disagree"):  # name who decided, as everywhere a decision shows
                deciders = self.review.deciders(frame)
                why = (f"decided by {' and '.join(deciders)}" if source == "adjudicated"
                       else f"adjudicators disagree: {', '.join(deciders)}")
            detail = f"votes: {said}   merged: {'undecided' if merged < 0 else merged} ({why})"
        self.detail.setText(detail)

    def _selection_changed(self, selection) -> None:
        self.timeline.set_selection(selection)
        if selection is not None:
            start, stop = selection
            self.detail.setText(f"frames {start + 1}–{stop} selected ({stop - start}): 1 or 0 labels them all")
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
        if self.workspace.labels_changed(session):
            self.review_panel.show_data(self.review)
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
        elif self.labels is not None:
            self.timeline.set_lanes([(f"{self.annotator} (you)", self.labels.labels, False)])
        else:
            self.timeline.set_lanes([("", np.full(self.ref.n_frames if self.ref else 0, ABSENT), False)])
        self._update_progress()

    def _update_progress(self) -> None:
        if self._own is None:
            self.progress.setRange(0, 1)
            self.progress.setValue(0)
            self.progress.setFormat("nobody is labelling: pick your name above")
            return
        done, total = self._own.progress()
        if self.review is not None:
            todo = self.review.needs_decision
            decided = int(np.count_nonzero(todo & self.review.decided()))
            self.progress.setRange(0, max(int(todo.sum()), 1))
            self.progress.setValue(decided)
            mine = "" if self.workspace.is_adjudicator else f" · your labels {done} / {total}"
            self.progress.setFormat(f"decided {decided} of {int(todo.sum())} frames waiting for a decision{mine}")
        else:
            self.progress.setRange(0, total)
            self.progress.setValue(done)
            self.progress.setFormat(f"labelled {done} / {total} ({percent_done(done, total)}%)")

    # -- review mode --------------------------------------------------------------------------
    def set_review_mode(self, on: bool) -> bool:
        """Show everyone's labels and the disagreements (1 / 0 then adjudicate), or go blind again."""
        on = bool(on)
        if on == self.review_mode:
            self._sync_review_box()
            return True
        if on:
            self.keys.release_hold()
            try:
                question = self.workspace.review_question()
                if question is not None and not self.ask(question):
                    self._sync_review_box()
                    self.say("review mode stays off: you are labelling blind")
                    return False
                said = self.workspace.start_review()
            except UsdemoError as exc:
                self.say(str(exc), error=True)
                self._sync_review_box()
                return False
            review = self.review
            self.review_panel.show_data(review)
            self.review_panel.show()
            width = max(self.sides.width(), 900)
            side = min(640, int(width * 0.4))
            self.sides.setSizes([width - side, side])
            self._review_timer.start()
            self.say(said)
        else:
            self.keys.release_hold()
            self._review_timer.stop()
            self.review_panel.hide()
            said = self.workspace.stop_review()
            if said:
                self.say(said)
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

    def jump_to_next_marker(self) -> int | None:
        """M: the next marker set while recording (wrapping round)."""
        frame = self.workspace.marker_after(self._wanted)
        if frame is None:
            self.say("this recording has no markers (Ctrl+M sets one while recording)")
        elif self.session is not None:
            self.session.go_to(frame)
        return frame

    def jump_to_next_open(self) -> int | None:
        """U: the next unlabelled frame, or in review mode the next open disagreement."""
        frame, said = self.workspace.next_open()
        if said:
            self.say(said)
        return frame

    def save_merged(self) -> bool:
        """Merge everyone's labels and your decisions and write merged.csv / merged.json."""
        if self.ref is None:
            return False
        try:
            said = self.workspace.save_merged()
        except (UsdemoError, OSError) as exc:  # OSError: a read-only study, a full disk
            self.say(describe(exc), error=True)
            return False
        self.say(said)
        self.study_written.emit("merges", str(self.recording_path))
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
