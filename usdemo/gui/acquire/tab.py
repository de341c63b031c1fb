"""The Acquire tab: every stream's health at a glance, the live video and plots, and recording.

A thin view over :class:`~usdemo.acquire.session.RigSession`: buttons call the session,
and one QTimer (25 Hz) polls it and redraws from the acquisition's ring buffers. The
devices stream only while this tab is shown or a recording is on (:meth:`AcquireTab.set_shown`,
called by the window): on another tab the session stops them, and the timer only polls. The
devices read in the core's threads and the recorder writes in its own, so a slow redraw
only makes the preview skip frames; it never costs the file a sample.
"""

from __future__ import annotations

import logging
import time

from PySide6.QtCore import Qt, QTimer, Signal
from PySide6.QtWidgets import (QApplication, QFileDialog, QHBoxLayout, QLabel, QMessageBox, QPushButton,
                               QSplitter, QVBoxLayout, QWidget)

from usdemo.acquire.rig import RigConfig, load_rig, simulated_config
from usdemo.rig import build_rig
from usdemo.errors import UsdemoError
from usdemo.gui.acquire.device_panel import COLOURS, DevicePanel
from usdemo.gui.acquire.live_plots import LivePlots
from usdemo.acquire.pacing import PreviewPacer
from usdemo.acquire.session import Notice, RigSession, describe
from usdemo.acquire.health import SHORT_NAMES, UNITS
from usdemo.gui.acquire.session_panel import SessionPanel, format_bytes
from usdemo.gui.acquire.video_view import VideoView
from usdemo.study import Study

log = logging.getLogger(__name__)

STATUS_S = 0.16  # status figures about 6 times a second: text layout costs more than curves
HIDDEN_PERIOD_MS = 500  # another tab is shown: poll the session twice a second, draw nothing


class AcquireTab(QWidget):
    message = Signal(str, str)  # (level, text) for the window's status bar
    recording_saved = Signal(str)  # path of a recording just closed (the Annotate tab lists it)

    def __init__(self, study: Study, rig_config: RigConfig | None = None, parent=None, autostart: bool = True):
        super().__init__(parent)
        self.session = RigSession(study, rig_config, build_rig=build_rig)
        self._last_status_s = 0.0
        self._closed = False
        self._saved = None  # the last recording's final status this tab has reported
        self._subject = ""  # the subject of the recording running now
        self._shown = True
        self.pacer = PreviewPacer()

        self.rig_label = QLabel()
        self.rig_label.setStyleSheet("font-weight:bold;")
        self.open_rig_button = QPushButton("Open rig file…")
        self.open_rig_button.setToolTip("use the devices described in a rig TOML file (docs/rig.md)")
        self.open_rig_button.clicked.connect(self._open_rig_clicked)
        self.sim_rig_button = QPushButton("Simulated rig")
        self.sim_rig_button.setToolTip("use the simulated patient and devices (no hardware needed)")
        self.sim_rig_button.clicked.connect(lambda: self._guard(self.load_rig, simulated_config()))
        self.busy_label = QLabel("")
        self.busy_label.setStyleSheet("color:#555;")
        self.pace_label = QLabel("")
        self.pace_label.setStyleSheet("color:#555;")
        top = QHBoxLayout()
        top.addWidget(QLabel("Rig:"))
        top.addWidget(self.rig_label)
        top.addWidget(self.busy_label)
        top.addStretch(1)
        top.addWidget(self.pace_label)
        top.addWidget(self.open_rig_button)
        top.addWidget(self.sim_rig_button)

        # The band over the cards: the devices' one-line summary, and the message banner beside
        # it. The band's height is fixed, so a message never pushes the view down.
        self.banner = QLabel("")
        self.banner.setObjectName("banner")
        self.banner.setWordWrap(True)
        self.banner.hide()
        self._banner_about = ""  # "subject" while the banner asks for the subject

        self.devices = DevicePanel()
        self.devices.reconnect_requested.connect(lambda name: self._guard(self.session.reconnect, name))
        band = QWidget()
        band.setFixedHeight(2 * self.banner.fontMetrics().lineSpacing() + 12)
        band_row = QHBoxLayout(band)
        band_row.setContentsMargins(0, 0, 0, 0)
        self.devices.summary.setWordWrap(True)
        band_row.addWidget(self.devices.summary, 2)
        band_row.addWidget(self.banner, 3)

        self.video = VideoView()
        self.video.setMinimumSize(320, 240)
        self.video.roi_edited.connect(lambda roi: self._guard(self._roi_edited, roi))
        self.roi_label = QLabel("")
        self.roi_pending = QLabel("")
        self.roi_pending.setStyleSheet(f"color:{COLOURS['warn']}; font-weight:bold;")
        self.whole_frame_button = QPushButton("Whole frame")
        self.whole_frame_button.setToolTip("record the whole video frame")
        self.whole_frame_button.clicked.connect(lambda: self._guard(self._whole_frame))
        roi_row = QHBoxLayout()
        roi_row.addWidget(self.roi_label)
        roi_row.addWidget(self.roi_pending, 1)
        roi_row.addWidget(self.whole_frame_button)
        video_box = QWidget()
        vlay = QVBoxLayout(video_box)
        vlay.setContentsMargins(0, 0, 0, 0)
        vlay.addWidget(self.video, 1)
        vlay.addLayout(roi_row)

        self.plots = LivePlots()
        split = QSplitter(Qt.Horizontal)
        split.addWidget(video_box)
        split.addWidget(self.plots)
        split.setStretchFactor(0, 5)
        split.setStretchFactor(1, 4)
        split.setChildrenCollapsible(False)
        split.setSizes([520, 430])
        self.plots.setMinimumWidth(300)

        self.panel = SessionPanel()
        self.panel.setFixedWidth(300)
        self.panel.record_clicked.connect(lambda: self._guard(self.record))
        self.panel.stop_clicked.connect(lambda: self._guard(self.session.stop_recording))
        self.panel.marker_clicked.connect(lambda: self._guard(self._marker))
        self.panel.subject.textChanged.connect(self._subject_changed)

        middle = QHBoxLayout()
        middle.addWidget(split, 1)
        middle.addWidget(self.panel)
        layout = QVBoxLayout(self)
        layout.setContentsMargins(8, 6, 8, 6)
        layout.addLayout(top)
        layout.addWidget(band)
        layout.addWidget(self.devices)
        layout.addLayout(middle, 1)

        self._show_rig()
        self.timer = QTimer(self)
        self.timer.setTimerType(Qt.CoarseTimer)
        self.timer.timeout.connect(self._tick)
        self.timer.start(self.pacer.period_ms)
        if autostart:
            self._guard(self.session.start)

    # -- actions ----------------------------------------------------------------------------
    def load_rig(self, config: RigConfig) -> None:
        """Switch to another rig (not during a recording)."""
        self.session.start(config)
        self._show_rig()

    def record(self) -> None:
        subject, operator, notes = self.panel.values()
        if not subject.strip():
            self.panel.flag_subject(True)
            self._notify(Notice("error", "enter the subject's pseudonym first (a pseudonym, never the patient's name)"))
            self._banner_about = "subject"
            return
        problems = self.session.problems()
        if problems and self.session.acquisition is not None and self.session.acquisition.running:
            answer = QMessageBox.question(self, "Record anyway?",
                                          "Not receiving: " + ", ".join(problems) + ".\n\nRecord without them?")
            if answer != QMessageBox.Yes:
                return
        path = self.session.begin_recording(subject, operator, notes)
        self._subject = subject.strip()
        self.panel.show_file(str(path.name))
        self.panel.show_last("")
        self._refresh_status()

    def _subject_changed(self, text: str) -> None:
        self.panel.subject_filled()
        if text.strip():
            self.panel.flag_subject(False)
            if self._banner_about == "subject" and self.banner.isVisibleTo(self):
                self.banner.hide()
                self._banner_about = ""

    def _marker(self) -> None:
        text = self.session.marker(self.panel.marker_text.text())
        self.panel.marker_text.clear()
        self._notify(Notice("info", f"marker written: {text}"))

    def _open_rig_clicked(self) -> None:
        path, _ = QFileDialog.getOpenFileName(self, "Open a rig file", "", "Rig files (*.toml);;All files (*)")
        if path:
            self._guard(lambda: self.load_rig(load_rig(path)))

    def _roi_edited(self, roi) -> None:
        applied = self.session.set_roi(roi)
        if not applied:
            self._notify(Notice("warn", "the new region of interest applies when this recording ends"))
        self._show_roi()

    def _whole_frame(self) -> None:
        self.video.set_roi(None)
        self._roi_edited(None)

    def _guard(self, fn, *args) -> None:
        """Run a user action; a mistake or a device error becomes a message, never a crash."""
        try:
            fn(*args)
        except UsdemoError as exc:
            self._notify(Notice("error", str(exc)))
        except Exception as exc:  # a bug: say so where the user looks and keep the window up
            log.exception("action failed")
            self._notify(Notice("error", describe(exc)))

    def set_shown(self, shown: bool, where: str = "") -> None:
        """The window shows this tab (True), or the tab called ``where`` instead.

        The devices are needed only here: on another tab the session stops them (never a
        recording: it goes on, and the devices stop once it has ended), and they start
        again when this tab is shown.
        """
        if shown == self._shown:
            return
        self._shown = shown
        if shown:
            self.timer.setInterval(self.pacer.period_ms)
            self.session.set_needed(True)
            return
        self.timer.setInterval(HIDDEN_PERIOD_MS)
        self.session.set_needed(False, f"while the {where} tab is shown; they start again on the Acquire tab")
        if self.session.recording:
            self.message.emit("info", f"the recording goes on while the {where} tab is shown")

    # -- the timer ---------------------------------------------------------------------------
    def _tick(self) -> None:
        try:
            for notice in self.session.poll():
                self._notify(notice)
            saved = self.session.last_status
            if saved is not None and saved is not self._saved:  # a recording just ended and its file is closed
                self._saved = saved
                self.panel.next_subject(self._subject)
                self.panel.show_last("")
                self.recording_saved.emit(saved.path)
            if self.isVisible():
                frame = self.session.latest_frame()
                if frame is not None:
                    self.video.show_frame(*frame)
                self.plots.update_from(self.session)
            now = time.monotonic()
            if now - self._last_status_s >= STATUS_S:
                self._last_status_s = now
                self._refresh_status()
        except Exception as exc:  # keep redrawing whatever one refresh tripped on
            log.exception("refresh failed")
            self._notify(Notice("error", describe(exc)))

    def _refresh_status(self) -> None:
        s = self.session
        snap = s.snapshot()
        self.devices.show_health(snap.health)
        rec = s.recorder
        if rec is not None:
            state = "stopping" if s.stopping else ("recording" if rec.state == "recording" else "arming")
        else:
            running = s.state == "running" and s.acquisition is not None and s.acquisition.running
            state = "idle" if running else "unavailable"
        self.panel.set_state(state)
        last_size = s.last_status.file_bytes if s.last_status is not None else None
        self.panel.show_status(snap.recorder, snap.free_bytes, s.markers, snap.minutes_left, last_size)
        if state == "idle" and s.last_status is not None and not self.panel.last.text():
            self.panel.show_last(*self._summary(s.last_status))
        idle = rec is None and not s.busy
        self.devices.set_buttons_enabled(idle and s.acquisition is not None)
        self.open_rig_button.setEnabled(idle)
        self.sim_rig_button.setEnabled(idle)
        self.busy_label.setText(f"({s.busy}…)" if s.busy else "")
        if s.state == "starting":
            self.video.show_message(f"starting the {s.config.name}…")
        elif s.state == "failed":
            self.video.show_message("the rig did not start: see the message above")
        elif s.state == "paused":
            self.video.show_message("devices stopped while another tab was shown")
        self._show_roi()
        self.plots.show_values()
        if self._shown:  # the pacer weighs this tab's own drawing: none while hidden
            self._pace(snap)

    def _pace(self, snap) -> None:
        """Slow the preview when the GUI takes too much CPU or the video starts losing frames."""
        streams = [st for st in snap.streams.values() if st is not None]
        lost = sum(st.queue_drops for st in streams)
        video = [st for st in streams if st.name == "video"]
        lost += sum(st.dropped for st in video)  # a capture card overruns when its reader is starved
        allowed = max(1.0, 0.02 * video[0].nominal_rate_hz) if video else 1.0
        period = self.pacer.update(time.monotonic(), time.thread_time(), lost, allowed)
        if period != self.timer.interval():
            self.timer.setInterval(period)
        reason = self.pacer.reason
        self.pace_label.setText(f"preview slowed to {1000 / period:.0f} Hz: {reason}" if reason else "")

    @staticmethod
    def _summary(status) -> tuple[str, str]:
        """The last recording in two short lines, and every stream's counts for the tooltip."""
        head = f"Last recording: {status.elapsed_s:.1f} s, {format_bytes(status.file_bytes)}"
        if status.stop_reason != "stopped by user":
            head += f" ({status.stop_reason})"
        losses, counts = [], [f"{status.stop_reason}"]
        for name, st in status.streams.items():
            unit = UNITS.get(name, "samples")
            lost = st.dropped + st.queue_drops
            if lost:
                losses.append(f"{SHORT_NAMES.get(name, name)} {lost}")
            counts.append(f"{SHORT_NAMES.get(name, name)}: {st.written} {unit} written, {lost} lost")
        return head + "\n" + ("lost: " + ", ".join(losses) if losses else "nothing lost"), "\n".join(counts)

    def _show_roi(self) -> None:
        acq = self.session.acquisition
        if acq is None:
            self.roi_label.setText("")
            self.roi_pending.setText("")
            self.video.show_recorded(None)
            return
        current = acq.roi.current
        hw = self.video.frame_hw
        if current is None:
            whole = f"{hw[1]}×{hw[0]}, " if hw else ""
            self.roi_label.setText(f"Recorded region: {whole}whole frame")
        else:
            x, y, w, h = current
            self.roi_label.setText(f"Recorded region: {w}×{h} at ({x}, {y})")
        if acq.roi.has_pending:
            self.roi_pending.setText("new region pending until the recording ends")
            self.video.show_recorded(self.video.recorded_roi_or_frame(current))
        else:
            self.roi_pending.setText("")
            self.video.show_recorded(None)

    def _show_rig(self) -> None:
        cfg = self.session.config
        where = f" — {cfg.path}" if cfg.path else ""
        self.rig_label.setText(f"{cfg.name}{where}")
        self.devices.set_streams(list(cfg.devices))
        roi = cfg.devices.get("video", {}).get("roi")
        self.video.set_roi(tuple(roi) if roi is not None else None)

    def _notify(self, notice: Notice) -> None:
        self._banner_about = ""
        if notice.level == "info":
            self.banner.hide()
        else:
            colour = COLOURS["bad"] if notice.level == "error" else COLOURS["warn"]
            fg = "white" if notice.level == "error" else "black"
            self.banner.setText(notice.text)
            self.banner.setStyleSheet(f"background:{colour}; color:{fg}; padding:4px; font-weight:bold;")
            self.banner.show()
        self.message.emit(notice.level, notice.text)

    # -- the study and the end -----------------------------------------------------------------
    def set_study(self, study: Study) -> None:
        if self.session.recording:
            raise UsdemoError("stop the recording before opening another study")
        self.session.study = study

    def study_changed(self, change) -> None:
        """The study's folder changed: the Acquire tab shows devices, not the study's contents."""

    def may_close(self) -> bool:
        """Asked before the window closes: a running recording is stopped only if the user says so."""
        if self._closed or not self.session.recording:
            return True
        answer = QMessageBox.question(
            self, "Stop the recording?",
            "A recording is running. Stop it, close the file and quit?",
            QMessageBox.Yes | QMessageBox.No, QMessageBox.No)
        return answer == QMessageBox.Yes

    def shutdown(self) -> bool:
        """The window closes (``may_close`` has asked): stop any recording, close its file and the devices.

        True when the recording's file was closed in time.
        """
        if self._closed:
            return True
        self.timer.stop()
        QApplication.setOverrideCursor(Qt.WaitCursor)
        try:
            closed = self.session.shutdown()
        finally:
            QApplication.restoreOverrideCursor()
        if not closed:
            log.error("the recording's writer did not finish in time; the file keeps its last flushed state")
        for notice in self.session.poll():
            log.info("%s", notice.text)
        self._closed = True
        return closed
