"""The Guide view: a run's proposals frame by frame on a recording, or live on the Acquire tab's rig.

The runs and recordings to choose from are read off the GUI thread (usdemo.gui.study_reader,
:func:`read_choices`) and offered when read.
"""

from __future__ import annotations

import math
import time
from collections import deque
from html import escape
from pathlib import Path

import numpy as np
import pyqtgraph as pg
from PySide6.QtCore import Qt, QTimer, Signal
from PySide6.QtWidgets import QGridLayout, QLabel, QSlider, QSplitter, QVBoxLayout, QWidget

from usdemo.gui.model.guide_controls import GuideControls
from usdemo.gui.model.guide_widgets import (CandidateCloud, ForceBars, OrientationView, PaintLedger, QGauge, plain_axes,
                                           q_colour)
from usdemo.gui.study_reader import ReadsTheStudy, StudyReader
from usdemo.gui.worker import JobWorker
from usdemo.guide.replay import RecordingGuide, decision_view
from usdemo.jobs import Progress
from usdemo.model import runs as core

LIVE_GUIDANCE = "live guidance"  # how the view says it needs the rig's devices (RigSession.set_needed)
# Frames are numbered from 1 on screen, as in the Annotate tab; `usdemo guide --frames` counts from 0.
FIRST_DECISIONS = 3  # made when a recording is opened, so the view opens with something to read
RENDER_MS = 30  # live: how often the view looks for a decision to draw (the newest; older ones are skipped)
UNPAINTED_S = 0.5  # live: draw anyway when the last decision has not been painted for this long
LIVE_CURVE = 600  # live: decisions the Q curve keeps
LIVE_STEP = 100  # live: the timeline's decision axis moves in steps of this many
READING = "reading the study…"
NO_RUN = "No trained run in this study yet: train one in the Train view"


def read_choices(study):
    """(the runs the view can open, the recordings to guide on, labelled first): read from the study's files,
    off the GUI thread."""
    runs = [r for r in core.list_runs(study.runs_dir)
            if r.checkpoint is not None and r.config.get("variant") != "image"]
    statuses = [s for s in core.recording_statuses(study) if s.source != "unreadable"]
    # Labelled recordings first: their labels go beneath the timeline.
    return runs, [s.path for s in statuses if s.usable] + [s.path for s in statuses if not s.usable]


def _open_job(checkpoint, recording, sampler, n, seed, study, stop):
    """Load the model and the recording (off the GUI thread: a VGG-16 file is half a gigabyte), then Q along it."""
    yield Progress("prepare", message=f"loading {checkpoint.parent.name}")
    guide = RecordingGuide.load(checkpoint, recording, sampler, n, seed, study=study)
    try:
        frames, q = yield from guide.q_along(max(1, guide.n_frames // 300), stop)
    except BaseException:
        guide.close()
        raise
    return guide, frames, q


def _decide_job(guide: RecordingGuide, frame: int):
    d = guide.decide(frame)
    image = guide.rec.frame(frame)
    result = (frame, d, image, None if d is None else decision_view(d))
    yield Progress("done", result=result)
    return result


class GuideView(ReadsTheStudy, QWidget):
    message = Signal(str, str)
    study_read = Signal()  # a read of the study ended (its runs and recordings are offered, or the failure said)

    def __init__(self, study, rig_session=None, parent=None):
        super().__init__(parent)
        self.study, self.rig_session = study, rig_session
        self.runs: list[core.RunSummary] = []
        self.recordings: list[Path] = []
        self.shown_root: Path | None = None  # the study whose runs and recordings are offered (None: not read yet)
        self.reader = StudyReader(self, lambda: self.study, read_choices, self._show_read, self._read_failed,
                                  "guide reading")
        self.guide: RecordingGuide | None = None
        self.worker: JobWorker | None = None
        self.pending: int | None = None
        self.frame = 0
        self.decisions: dict[int, object] = {}
        self.shown: dict | None = None  # decision_view of what is on screen
        self.decision = None
        self.live_times: deque[float] = deque(maxlen=1000)
        self.live_q: deque[tuple[int, float]] = deque(maxlen=LIVE_CURVE)  # (decision number, Q)
        self.live_steps: deque[int] = deque(maxlen=1000)
        self.live_count = 0
        self.live_result = None
        self.latest = None  # live: the newest decision not drawn yet, (decision, image, view)
        self.live_x = None  # live: where the timeline's decision axis starts (moved in steps)
        self.switch = None  # live: the OpenIGTLink output (usdemo.guide.igtl_out.SenderSwitch)
        self.decider = None  # live: the guidance process (usdemo.guide.decider.Decider)
        self.threads = None  # live: torch's intra-op threads in the guidance process
        self.shown_id = 0  # counts decisions drawn; every panel is drawn from the same one
        self.renders, self.skipped = 0, 0
        self.last_render = 0.0
        self.render_timer = QTimer(self)
        self.render_timer.setInterval(RENDER_MS)
        self.render_timer.timeout.connect(self._render_latest)
        self.waiting = QTimer(self)
        self.waiting.setInterval(100)
        self.waiting.timeout.connect(self._wait_for_rig)
        self.waited = 0.0
        self.controls = GuideControls()
        c = self.controls
        c.load.clicked.connect(self.load)
        c.back.clicked.connect(lambda: self.step(-1))
        c.forward.clicked.connect(lambda: self.step(+1))
        c.play.toggled.connect(self._play)
        c.live.toggled.connect(self._live)
        c.igtl.toggled.connect(self._igtl_switched)
        self.player = QTimer(self)
        self.player.setInterval(200)
        self.player.timeout.connect(self._tick)
        self.slider = QSlider(Qt.Horizontal)
        self.slider.sliderReleased.connect(lambda: self.go_to(self.slider.value()))
        self.slider.valueChanged.connect(lambda v: None if self.slider.isSliderDown() else self.go_to(v))
        self.frame_label = QLabel()
        self.image_view = pg.GraphicsLayoutWidget()
        self.image_box = self.image_view.addViewBox(lockAspect=True, invertY=True)
        self.image = pg.ImageItem(axisOrder="row-major")
        self.image_box.addItem(self.image)
        self.overlay = pg.TextItem(color="w", fill=pg.mkBrush(0, 0, 0, 150), anchor=(0, 0))
        self.image_box.addItem(self.overlay)
        self.timeline = pg.PlotWidget(title="Q along the recording (line), proposals (dots)")
        self.timeline.setBackground("w")
        plain_axes(self.timeline)
        self.timeline.setYRange(0, 1)
        self.timeline.setMaximumHeight(170)
        self.timeline.setLabel("bottom", "frame (from 1)")
        self.q_curve = self.timeline.plot([], [], pen=pg.mkPen("#333", width=1.5))
        self.proposal_dots = pg.ScatterPlotItem(size=8, brush=pg.mkBrush("#1f77b4"), pen=None)
        self.timeline.addItem(self.proposal_dots)
        self.cursor = pg.InfiniteLine(angle=90, pen=pg.mkPen("#d62728", width=2))
        self.timeline.addItem(self.cursor)
        self.labels_plot = pg.PlotWidget()
        self.labels_plot.setBackground("w")
        plain_axes(self.labels_plot)
        self.labels_plot.setMaximumHeight(60)
        self.labels_plot.hideAxis("left")
        self.labels_plot.setXLink(self.timeline)
        self.labels_strip = pg.ImageItem(axisOrder="row-major")
        self.labels_plot.addItem(self.labels_strip)
        self.labels_title = QLabel()
        self.gauge = QGauge()
        self.info = QLabel()
        self.info.setWordWrap(True)
        self.info.setTextInteractionFlags(Qt.TextSelectableByMouse)
        self.orientation = OrientationView()
        self.forces = ForceBars()
        self.cloud = CandidateCloud()
        self.notice = QLabel()
        self.notice.setWordWrap(True)
        self.notice.setStyleSheet("color:#b00020;")
        left = QWidget()
        lv = QVBoxLayout(left)
        lv.addWidget(self.image_view, 1)
        lv.addWidget(self.slider)
        lv.addWidget(self.frame_label)
        lv.addWidget(self.timeline)
        lv.addWidget(self.labels_title)
        lv.addWidget(self.labels_plot)
        right = QWidget()
        grid = QGridLayout(right)
        grid.addWidget(self.gauge, 0, 0)
        grid.addWidget(self.info, 0, 1)
        grid.addWidget(self.orientation, 1, 0)
        grid.addWidget(self.forces, 1, 1)
        grid.addWidget(self.cloud, 2, 0, 1, 2)
        split = QSplitter()
        split.addWidget(left)
        split.addWidget(right)
        split.setSizes([560, 700])
        layout = QVBoxLayout(self)
        layout.addWidget(self.controls)
        layout.addWidget(self.notice)
        layout.addWidget(split, 1)
        self.ledger = PaintLedger(self)
        for name, widget in (("image", self.image_view), ("gauge", self.gauge), ("text", self.info),
                             ("orientation", self.orientation), ("forces", self.forces), ("cloud", self.cloud)):
            self.ledger.watch(name, widget)
        self.set_study(study)

    # -- choosing (the study read off the GUI thread) ----------------------------------------------
    def refresh(self) -> None:
        """Re-read the study's runs and recordings off the GUI thread; offered when read (:attr:`study_read`).
        Until the study's first read is in, nothing of another study is offered and the view says it is reading."""
        if not self.study_shown:
            self.shown_root = None
            self.runs, self.recordings = [], []
            self.controls.set_choices([], [])
            self.notice.setText(READING)
        self.reader.request()

    def _show_read(self, read) -> None:
        self.runs, self.recordings = read
        self.shown_root = Path(self.study.root)
        self.controls.set_choices([r.name for r in self.runs], [p.name for p in self.recordings])
        if not self.runs:
            self.notice.setText(NO_RUN)
        elif self.notice.text() in (READING, NO_RUN) or self.notice.text().startswith("could not read the study"):
            self.notice.setText("")
        self.study_read.emit()

    def _read_failed(self, text: str) -> None:
        line = f"could not read the study: {text}"
        self.notice.setText(line)
        self.message.emit("error", line)
        self.study_read.emit()

    def load(self) -> bool:
        """Open the chosen run on the chosen recording; the first decisions follow."""
        if not self.study_shown:
            self.notice.setText(READING)  # the tab opens a run when the read is in
            return False
        self._stop_worker()
        if self.guide is not None:
            self.guide.close()
            self.guide = None
        c = self.controls
        if not self.runs or not self.recordings:
            self.notice.setText("Choose a trained run and a recording (train one in the Train view first)")
            return False
        run = self.runs[c.run.currentIndex()]
        path = self.recordings[c.recording.currentIndex()]
        args = (run.checkpoint, path, c.sampler.currentText(), c.n.value(), c.seed.value(), self.study.root)
        self.notice.setText(f"opening {run.name} on {path.name}…")
        self.decisions.clear()
        self.worker = JobWorker(lambda stop: _open_job(*args, stop), "guide", self)
        self.worker.finished.connect(self._opened)
        self.worker.failed.connect(self._failed)
        self.worker.start()
        return True

    def _labels(self) -> None:
        g = self.guide
        if g.labels is None:
            self.labels_strip.clear()
            self.labels_title.setText("No labels for this recording")
            return
        rgb = np.full((1, len(g.labels), 3), 200, np.uint8)
        rgb[0, g.labels == 1] = (44, 160, 44)
        rgb[0, g.labels == 0] = (214, 39, 40)
        self.labels_strip.setImage(rgb, autoLevels=False)
        self.labels_strip.setRect(0.5, 0, len(g.labels), 1)  # frame k (from 1) centred on k
        what = "annotators' merged labels" if g.label_source == "merged" else "phantom truth labels"
        self.labels_title.setText(f"Beneath: {what} (green good, red bad, grey undecided)")

    def _opened(self, result) -> None:
        self.worker = None
        self.guide, frames, q = result
        self.notice.setText("")
        self.timeline.setTitle("Q along the recording (line), proposals (dots)")
        self.slider.blockSignals(True)
        self.slider.setRange(0, self.guide.n_frames - 1)
        self.slider.blockSignals(False)
        self._labels()
        self.timeline.enableAutoRange(x=True)  # live guidance steps the range itself
        self.live_x = None
        self.q_curve.setData(frames[np.isfinite(q)] + 1, q[np.isfinite(q)])
        spread = np.arange(0, self.guide.n_frames, max(1, self.guide.n_frames // 20))
        self.first = [int(i) for i in spread if self.guide.valid(i)][:FIRST_DECISIONS]
        self.go_to(self.first.pop(0) if self.first else 0)

    # -- frames ---------------------------------------------------------------------------------
    def step(self, delta: int) -> None:
        if self.guide is not None:
            self.go_to(min(self.guide.n_frames - 1, max(0, self.frame + delta * self.controls.stride.value())))

    def go_to(self, frame: int) -> None:
        if self.guide is None:
            return
        if self.worker is not None:
            self.pending = int(frame)
            return
        self.frame = int(frame)
        self.worker = JobWorker(lambda stop, f=self.frame: _decide_job(self.guide, f), "guidance decision", self)
        self.worker.finished.connect(self._decided)
        self.worker.failed.connect(self._failed)
        self.worker.start()

    def _decided(self, result) -> None:
        self.worker = None
        frame, d, image, v = result
        self.show_decision(frame, d, image, v)
        if self.pending is not None:
            frame, self.pending = self.pending, None
            self.go_to(frame)
        elif getattr(self, "first", None):
            self.go_to(self.first.pop(0))

    def _play(self, on: bool) -> None:
        self.player.start() if on else self.player.stop()

    def _tick(self) -> None:
        if self.worker is None and self.guide is not None:
            if self.frame >= self.guide.n_frames - 1:
                self.controls.play.setChecked(False)
            else:
                self.step(+1)

    def _failed(self, text: str) -> None:
        self.worker = None
        self.render_timer.stop()
        self.switch = None
        self.decider = None  # the live job closed its process on the way out
        self.controls.port.setEnabled(True)
        self._release_rig()
        self.notice.setText(text)
        self.message.emit("error", text)
        self.controls.live.setChecked(False)

    # -- drawing ----------------------------------------------------------------------------------
    def show_decision(self, frame: int, d, image, v: dict | None = None, live: bool = False) -> None:
        """Draw one decision into every panel at once (``v``: its decision_view, made off the GUI thread)."""
        self.shown_id += 1
        self.renders += 1
        self.last_render = time.monotonic()
        self._draw(frame, d, image, v, live)
        self.ledger.rendered(self.shown_id)

    def _draw(self, frame: int, d, image, v, live: bool) -> None:
        self.frame = frame
        self.slider.blockSignals(True)
        self.slider.setValue(frame)
        self.slider.blockSignals(False)
        self.cursor.setValue(frame + 1)
        self.image.setImage(image, autoLevels=False, levels=(0, 255))
        if d is None:
            self.decision, self.shown = None, None
            self.frame_label.setText(f"frame {frame + 1}: no valid pose or force at this frame, so no proposal")
            self.overlay.setText("no pose or force")
            self.gauge.set_values(math.nan, math.nan)
            return
        self.decision, v = d, (v if v is not None else decision_view(d))
        self.shown = v
        if not live:  # live decisions are not kept: the Q curve counts them
            self.decisions[frame] = d
            xs = sorted(self.decisions)
            self.proposal_dots.setData([x + 1 for x in xs], [self.decisions[x].proposed.q for x in xs])
        self.gauge.set_values(v["q_current"], v["q_proposed"])
        move = v["advice"]
        lines = move.replace(", twist", "\ntwist").replace(", Fz", "\nFz")  # the overlay is narrow: a line each
        self.overlay.setText(f"Q {v['q_current']:.2f} → {v['q_proposed']:.2f}\n{lines}")
        self.overlay.setColor(q_colour(v["q_current"]))
        self.frame_label.setText(f"frame {frame + 1} of {self.guide.n_frames if self.guide else '-'}")
        self.info.setText(
            f"<b>Q now {v['q_current']:.3f}</b>, proposal {v['q_proposed']:.3f}<br><b>{escape(move)}</b><br>"
            f"{escape(v['why'])}<br>"
            f"sampler <b>{v['sampler']}</b>, N {v['n']}, {v['evaluations']} evaluations, "
            f"decision {v['ms']:.1f} ms")
        self.orientation.set_angles(v["angles_current"], v["angles_proposed"], v["turn_deg"], v["turn"])
        self.forces.set_forces(v["force_names"], v["force_current"], v["force_proposed"])
        self.cloud.set_candidates(v["offsets_deg"], v["candidate_q"], v["best"], v.get("cloud"))

    # -- live -------------------------------------------------------------------------------------
    def _live(self, on: bool) -> None:
        if not on:
            self.waiting.stop()
            if self.worker is not None:
                self.worker.stop()
            else:
                self._release_rig()
            return
        session = self.rig_session
        if not self.runs:
            self.notice.setText(NO_RUN if self.study_shown else READING)
            self.controls.live.setChecked(False)
            return
        if session is None or session.state in ("failed", "stopped"):
            self.notice.setText("Live guidance reads the Acquire tab's rig: start it there (the simulated rig by default)")
            self.controls.live.setChecked(False)
            return
        # The window stops the devices while another tab is shown: guidance needs them, and
        # says so for as long as it runs (a visit to the Acquire tab and back, or the end of
        # a recording, must not stop them under it).
        session.set_needed(True, by=LIVE_GUIDANCE)
        if session.state != "running" or session.acquisition is None:
            self.notice.setText("starting the rig's devices for live guidance…")
            self.waited = time.monotonic()
            self.waiting.start()
            return
        self._start_live()

    def _wait_for_rig(self) -> None:
        session = self.rig_session
        if session.state == "running" and session.acquisition is not None:
            self.waiting.stop()
            self._start_live()
        elif session.state in ("failed", "stopped") or time.monotonic() - self.waited > 60:
            self.waiting.stop()
            self._release_rig()
            self.notice.setText(f"the rig did not start: {session.error or session.state}; see the Acquire tab")
            self.controls.live.setChecked(False)

    def _release_rig(self) -> None:
        if self.rig_session is not None and LIVE_GUIDANCE in self.rig_session.needed_by:
            self.rig_session.set_needed(False, "after live guidance; they start again on the Acquire tab", by=LIVE_GUIDANCE)

    def _start_live(self) -> None:
        """Live decisions are made in a process of their own (usdemo.guide.decider): in a thread of this one,
        their GIL-holding Python (sampling, Rotation, the accept rule) kept the GUI thread waiting. A thread
        here only relays: it hands the process the newest frame, sends each proposal over OpenIGTLink and
        leaves the newest answer for the render timer."""
        from usdemo.guide.decider import Decider, guide_in_process
        from usdemo.guide.igtl_out import SenderSwitch

        session = self.rig_session
        self._stop_worker()
        c = self.controls
        run = self.runs[c.run.currentIndex()]
        sampler, n, seed, rate = c.sampler.currentText(), c.n.value(), c.seed.value(), c.rate.value()
        acquisition = session.acquisition
        self.live_times.clear()
        self.live_steps.clear()
        self.live_q.clear()
        self.live_count, self.latest, self.decisions = 0, None, {}
        self.live_x = None
        self.proposal_dots.setData([], [])
        self.labels_strip.clear()
        self.labels_title.setText("Live: no labels yet (the timeline counts decisions)")
        self.timeline.setTitle("Q of each live decision")
        switch = self.switch = SenderSwitch(c.igtl.isChecked(), c.port.value())
        c.port.setEnabled(not c.igtl.isChecked())
        # The thread policy (usdemo/guide/threads.py) is applied in the process: its torch is its own.
        decider = self.decider = Decider(run.checkpoint, sampler, n, None, seed, rig_running=True)
        self.threads = None

        def job(stop):
            try:
                return (yield from guide_in_process(decider, acquisition, switch, max_rate_hz=rate, stop=stop))
            finally:
                switch.close()

        self.notice.setText("")
        self.worker = JobWorker(job, "live guidance", self, newest_step_only=True)
        self.worker.progress.connect(self._live_step)
        self.worker.finished.connect(self._live_done)
        self.worker.failed.connect(self._failed)
        self.worker.start()
        self.render_timer.start()

    def _igtl_switched(self, on: bool) -> None:
        """The OpenIGTLink switch works during live guidance too: the loop opens or closes the server at its next proposal."""
        if self.switch is not None:
            self.switch.want(on, self.controls.port.value())
            self.controls.port.setEnabled(not on)

    def _live_step(self, record) -> None:
        """Only note the newest decision: drawing is the render timer's, within its budget."""
        if record.kind == "prepare" and record.message:  # loading the model in the guidance process takes seconds
            self.frame_label.setText(f"live: {record.message}…")
        if record.kind != "step" or record.result is None:
            return
        image, v = record.detail  # the result is an Answer of the guidance process (a Decision in tests)
        if self.decider is not None and self.threads is None:
            self.threads = self.decider.threads
        self.skipped += max(0, record.step - self.live_count - 1)  # replaced in the worker before they got here
        self.live_count = record.step
        self.live_times.append(time.monotonic())
        self.live_steps.append(record.step)
        self.live_q.append((record.step, v["q_current"]))
        if self.latest is not None:
            self.skipped += 1
        self.latest = (record.result, image, v)
        self._render_latest()

    def _render_latest(self) -> None:
        """Draw the newest decision, unless the panels have not yet painted the last one (then it waits).

        Live, the render timer takes the newest decision from the worker itself: the loop's
        thread sends the GUI thread nothing per decision, so however fast it decides, the
        GUI thread's queue holds only what the window itself needs (input, paints, timers).
        """
        self._igtl_state()
        if self.latest is None and self.worker is not None and self.worker.newest_step_only:
            record = self.worker.take_step()
            if record is not None:
                self._live_step(record)
                return
        if self.latest is None:
            return
        if not self.ledger.settled() and time.monotonic() - self.last_render < UNPAINTED_S:
            return
        d, image, v = self.latest
        self.latest = None
        curve = np.asarray(self.live_q, float)
        self.q_curve.setData(curve[:, 0], curve[:, 1])
        # The decision axis moves in steps of LIVE_STEP, not by one each decision (which would rebuild the
        # timeline's axis, and the labels' linked to it, at every paint).
        start = int(curve[0, 0]) // LIVE_STEP * LIVE_STEP
        if start != self.live_x:
            self.live_x = start
            self.timeline.setXRange(start + 0.5, start + LIVE_CURVE + LIVE_STEP + 0.5, padding=0)
        self.show_decision(int(v["frame"]), d, image, v, live=True)
        self.frame_label.setText(f"live decision {v['frame'] + 1}, {self.live_rate():.1f} decisions/s{self._igtl_line()}")

    def _igtl_state(self) -> None:
        switch = self.switch
        if switch is not None and switch.error:
            text, switch.error = switch.error, ""
            c = self.controls
            c.igtl.blockSignals(True)
            c.igtl.setChecked(False)
            c.igtl.blockSignals(False)
            c.port.setEnabled(True)
            self.notice.setText(text)
            self.message.emit("error", text)

    def _igtl_line(self) -> str:
        switch = self.switch
        if switch is None or not switch.on or switch.address is None:
            return ""
        host, port = switch.address
        return f"; OpenIGTLink on {host}:{port}, {switch.sent} sent"

    def live_rate(self) -> float:
        """Decisions a second over the last few deliveries (each delivery says how many the loop has made)."""
        t, k = list(self.live_times)[-20:], list(self.live_steps)[-20:]
        return (k[-1] - k[0]) / (t[-1] - t[0]) if len(t) > 1 and t[-1] > t[0] else 0.0

    def _live_done(self, result) -> None:
        last = self.worker.take_step() if self.worker is not None else None
        if last is not None:
            self._live_step(last)
        self.worker = None
        self.render_timer.stop()
        self._render_latest_now()
        self._igtl_state()
        self.switch = None
        self.decider = None  # closed by the live job as it ended
        self.controls.port.setEnabled(True)
        self.live_result = result
        self._release_rig()
        self.controls.live.setChecked(False)
        sent = f", {result.sent} sent over OpenIGTLink" if result is not None and result.address else ""
        self.message.emit("info", f"live guidance: {result.count if result else 0} proposals{sent}")

    def _render_latest_now(self) -> None:
        if self.latest is not None:
            self.last_render = 0.0
            self._render_latest()

    def _stop_worker(self, wait: bool = False) -> None:
        """Leave the running job: it stops at its next step and is not heard from again (waited for only on shutdown)."""
        if self.worker is not None:
            self.worker.detach()
            if wait:
                self.worker.close()
            self.worker = None
        self.pending = None
        self.first = []

    def closeEvent(self, event) -> None:
        self.reader.close()  # a read still running is not offered in a closed view
        super().closeEvent(event)

    def shutdown(self) -> bool:
        self.reader.close()
        self.player.stop()
        self.render_timer.stop()
        self.waiting.stop()
        self._stop_worker(wait=True)
        if self.decider is not None:  # the live job closes it; this is for a job that did not end in time
            self.decider.close()
            self.decider = None
        if self.guide is not None:
            self.guide.close()
            self.guide = None
        return True
