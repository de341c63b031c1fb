"""Live guidance with the window alive: the cloud drawn within a budget, one decision in every panel, a burst of
decisions drawn once, the OpenIGTLink switch live while guidance runs, the decisions made in a process of their own
that ends with the view and says in one line why it could not start or stopped (pytest-qt, offscreen)."""

import statistics
import time

import numpy as np
import pytest
from PySide6.QtCore import Qt

from usdemo.guide import Bound, FunctionScorer, Guide, make_sampler
from usdemo.guide.replay import decision_view
from usdemo.gui.model.guide_view import GuideView
from usdemo.gui.model.guide_widgets import CandidateCloud
from usdemo.jobs import Progress

TIMEOUT_MS = 120_000


def _decisions(k, n=1000):
    scorer = FunctionScorer(lambda q, w, ctx: 1.0 / (1.0 + np.abs(w[:, 2] - 8.0)) + 0.1 * q[:, 1])
    guide = Guide(scorer, make_sampler("uniform"), Bound(), n=n)
    image = np.zeros((48, 64), np.uint8)
    return [(guide.decide(image, [0.9, 0.1, -0.2, 0.3], [0, 0, 4.0 + 0.1 * i, 0, 0, 0], frame=i), image)
            for i in range(k)]


def test_the_candidate_cloud_is_one_image_drawn_within_a_few_ms(qtbot):
    cloud = CandidateCloud()
    qtbot.addWidget(cloud)
    cloud.resize(600, 400)
    cloud.show()
    views = [decision_view(d) for d, _ in _decisions(8)]
    cpu = []
    for v in views:
        t0 = time.thread_time()  # this thread's CPU time: what the GUI thread spends, whatever else the machine runs
        cloud.set_candidates(v["offsets_deg"], v["candidate_q"], v["best"], v["cloud"])
        cloud.grab()  # the paint included
        cpu.append(time.thread_time() - t0)
    assert cloud.n == 1000 and cloud.image.image.shape == (48, 48)
    assert len(cloud.chosen.data) == 1
    assert statistics.median(cpu) < 0.015, f"{1e3 * statistics.median(cpu):.1f} ms of GUI-thread CPU per cloud"


def test_a_burst_of_decisions_is_drawn_once_into_every_panel(qtbot, shown_guide_view):
    view = shown_guide_view
    made = _decisions(30)
    # What a busy GUI thread finds queued: 30 decisions at once. It draws the newest; none is drawn twice.
    for i, (d, image) in enumerate(made):
        view._live_step(Progress("step", step=i + 1, result=d, detail=(image, decision_view(d))))
    view.render_timer.start()
    last = made[-1][0]
    qtbot.waitUntil(lambda: view.latest is None and view.ledger.settled(), timeout=TIMEOUT_MS)
    view.render_timer.stop()
    assert view.renders < 30 and view.skipped > 0
    assert view.shown["frame"] == last.frame == 29
    # Every panel painted that decision: overlay (in the image), gauge, text, orientation, forces, cloud.
    assert set(view.ledger.painted) == {"image", "gauge", "text", "orientation", "forces", "cloud"}
    assert all(i == view.shown_id for i in view.ledger.painted.values()), view.ledger.painted
    assert view.gauge.q == pytest.approx(last.current.q)
    assert f"Q {last.current.q:.2f}" in view.overlay.toPlainText()
    assert f"Q now {last.current.q:.3f}" in view.info.text()
    assert view.frame_label.text().startswith("live decision 30,")
    assert view.decisions == {}  # live decisions are not kept: an hour of guidance must not grow the window


def test_the_openigtlink_switch_works_while_live_guidance_runs(qtbot, study, make_tab):
    pyigtl = pytest.importorskip("pyigtl")
    from usdemo.guide.igtl_out import STRING_DEVICE
    from usdemo.guide.threads import guidance_threads
    from usdemo.gui.model.tab import ModelTab

    acquire = make_tab()
    tab = ModelTab(study, acquire.session)
    qtbot.addWidget(tab)
    tab.resize(1280, 800)
    tab.show()
    tab.show_view("guide")
    view = tab.guide
    qtbot.waitUntil(lambda: view.study_shown and not view.reading, timeout=TIMEOUT_MS)  # read off the GUI thread
    c = view.controls
    c.n.setValue(100)
    c.port.setValue(0)
    c.live.setChecked(True)
    qtbot.waitUntil(lambda: view.live_count >= 2, timeout=TIMEOUT_MS)
    assert view.threads == guidance_threads(rig_running=True)
    assert view.switch is not None and not view.switch.on
    qtbot.mouseClick(c.igtl, Qt.LeftButton, pos=c.igtl.rect().center())  # ticked during live guidance
    assert c.igtl.isChecked() and not c.port.isEnabled()
    qtbot.waitUntil(lambda: view.switch.on, timeout=TIMEOUT_MS)
    client = pyigtl.OpenIGTLinkClient(*view.switch.address)
    try:
        got = []
        qtbot.waitUntil(lambda: got.append(client.wait_for_message(STRING_DEVICE, timeout=0.05)) or any(got),
                        timeout=TIMEOUT_MS)
    finally:
        client.stop()
    qtbot.waitUntil(lambda: "OpenIGTLink on 127.0.0.1:" in view.frame_label.text(), timeout=TIMEOUT_MS)
    qtbot.mouseClick(c.igtl, Qt.LeftButton, pos=c.igtl.rect().center())  # and off again, still live
    qtbot.waitUntil(lambda: not view.switch.on, timeout=TIMEOUT_MS)
    c.live.setChecked(False)
    qtbot.waitUntil(lambda: view.worker is None, timeout=TIMEOUT_MS)
    assert view.live_result is not None, view.notice.text()
    assert view.live_result.sent >= 1 and view.live_result.count >= 2
    assert view.live_result.decisions == []  # counted, not kept
    assert c.port.isEnabled()


# -- the guidance process ------------------------------------------------------------------------


def _guide_view(qtbot, study, make_tab):
    acquire = make_tab()
    view = GuideView(study, acquire.session)
    qtbot.addWidget(view)
    view.resize(1280, 800)
    view.show()
    qtbot.waitExposed(view)
    qtbot.waitUntil(lambda: view.study_shown and not view.reading, timeout=TIMEOUT_MS)  # read off the GUI thread
    return view


def _children():
    """This process's guidance processes: multiprocessing's own list, and (on Linux) every child the kernel
    lists that multiprocessing spawned (multiprocessing's resource tracker, one per process, is not one)."""
    import multiprocessing
    import os
    from pathlib import Path

    found = {p.pid for p in multiprocessing.active_children()}
    for children in Path(f"/proc/{os.getpid()}/task").glob("*/children"):
        for pid in children.read_text().split():
            try:
                if "spawn_main" in Path(f"/proc/{pid}/cmdline").read_text():
                    found.add(int(pid))
            except OSError:  # ended meanwhile
                pass
    return found


def test_live_decisions_are_made_in_a_process_of_their_own_and_cost_this_one_little(qtbot, study, make_tab,
                                                                                  monkeypatch):
    import os

    from usdemo.guide.decision import Guide

    made_here = []
    real = Guide.decide
    monkeypatch.setattr(Guide, "decide", lambda self, *a, **k: made_here.append(1) or real(self, *a, **k))
    view = _guide_view(qtbot, study, make_tab)
    drawing = []  # the GUI thread's CPU per decision drawn (this thread's clock: the scheduler does not enter it)
    draw = view.show_decision

    def timed_draw(*args, **kwargs):
        t0 = time.thread_time()
        draw(*args, **kwargs)
        drawing.append(time.thread_time() - t0)

    monkeypatch.setattr(view, "show_decision", timed_draw)
    view.controls.live.setChecked(True)  # N = 1000, the paper's
    qtbot.waitUntil(lambda: view.live_count >= 3, timeout=TIMEOUT_MS)
    decider, relay = view.decider, view.worker._thread
    assert decider.pid in _children() and decider.pid != os.getpid()
    assert view.threads == decider.threads >= 1
    # The relay thread of this process only waits on the pipe: its CPU per decision is small beside the decision's.
    clock = time.pthread_getcpuclockid(relay.ident)
    cpu0, count0 = time.clock_gettime(clock), view.live_count
    qtbot.waitUntil(lambda: view.live_count >= count0 + 10 and len(drawing) >= 5, timeout=TIMEOUT_MS)
    relay_ms = 1e3 * (time.clock_gettime(clock) - cpu0) / (view.live_count - count0)
    assert made_here == []  # no decision was made in the window's process
    shown = view.shown
    assert shown is not None and shown["n"] == 1000 and shown["cloud"]["index"].shape == (48, 48)
    assert relay_ms < 15, f"{relay_ms:.1f} ms of relay-thread CPU per decision"
    assert statistics.median(drawing) < 0.025, f"{1e3 * statistics.median(drawing):.1f} ms of GUI-thread CPU a draw"
    view.controls.live.setChecked(False)
    qtbot.waitUntil(lambda: view.worker is None, timeout=TIMEOUT_MS)
    assert decider.closed and decider.pid not in _children()
    assert view.decider is None and view.live_result.count >= 13


def test_closing_the_view_during_live_guidance_leaves_no_process(qtbot, study, make_tab):
    view = _guide_view(qtbot, study, make_tab)
    view.controls.n.setValue(100)
    view.controls.live.setChecked(True)
    qtbot.waitUntil(lambda: view.live_count >= 1, timeout=TIMEOUT_MS)
    pid = view.decider.pid
    assert pid in _children()
    assert view.shutdown()  # what the window does on close
    assert pid not in _children()
    assert view.decider is None and view.worker is None


def test_a_model_that_cannot_load_says_so_in_one_line(qtbot, study, make_tab):
    view = _guide_view(qtbot, study, make_tab)
    view.runs[0].checkpoint.write_bytes(b"this is not a checkpoint" * 20)
    view.controls.live.setChecked(True)
    qtbot.waitUntil(lambda: not view.controls.live.isChecked(), timeout=TIMEOUT_MS)
    line = view.notice.text()
    assert "\n" not in line and "best.pt" in line and "corrupt" in line, line
    assert view.worker is None and view.decider is None and not _children()
    assert "live guidance" not in view.rig_session.needed_by  # the rig is given back


def test_a_guidance_process_that_dies_says_so_in_one_line(qtbot, study, make_tab):
    view = _guide_view(qtbot, study, make_tab)
    view.controls.n.setValue(100)
    view.controls.live.setChecked(True)
    qtbot.waitUntil(lambda: view.live_count >= 1, timeout=TIMEOUT_MS)
    view.decider.process.kill()
    qtbot.waitUntil(lambda: not view.controls.live.isChecked(), timeout=TIMEOUT_MS)
    line = view.notice.text()
    assert line.startswith("the guidance process stopped unexpectedly (killed by signal 9)") and "\n" not in line, line
    assert view.worker is None and not _children()


def test_live_decisions_keep_the_axes_still(shown_guide_view):
    """An axis whose range changes rebuilds its ticks at the next paint: most of a plot's cost to the GUI thread.
    Live, the timeline's decision axis moves in steps, the force bars' range only when a bar leaves it."""
    view = shown_guide_view
    ranges = {"timeline": set(), "forces": set()}
    for i, (d, image) in enumerate(_decisions(30, n=200)):
        view._live_step(Progress("step", step=i + 1, result=d, detail=(image, decision_view(d))))
        view._render_latest_now()
        ranges["timeline"].add(tuple(view.timeline.viewRange()[0]))
        ranges["forces"].add(tuple(view.forces.viewRange()[1]))
        lo, hi = view.forces.viewRange()[1]
        heights = np.concatenate([view.forces.current.opts["height"], view.forces.proposed.opts["height"]])
        assert lo <= heights.min() and heights.max() <= hi  # every bar within what is shown
    assert len(ranges["timeline"]) == 1 and len(ranges["forces"]) <= 4, ranges


def test_the_orientation_square_moves_only_when_the_probe_nears_its_edge(qtbot):
    from usdemo.gui.model.guide_widgets import OrientationView

    view = OrientationView()
    qtbot.addWidget(view)
    rng = np.random.default_rng(0)
    shown = set()
    for _ in range(20):  # the probe trembles by half a degree, the proposals by a few
        now = np.array([0.0, 10.0, -5.0]) + rng.uniform(-0.5, 0.5, 3)
        view.set_angles(now, now + rng.uniform(-3, 3, 3), 3.0)
        shown.add(view.shown)
    assert len(shown) == 1
    view.set_angles(np.array([0.0, 30.0, -5.0]), np.array([0.0, 31.0, -5.0]), 1.0)  # moved well away
    (x0, x1), (y0, y1) = view.viewRange()
    assert x0 < 30.0 < x1 and y0 < -5.0 < y1 and view.shown not in shown
