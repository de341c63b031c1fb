"""Live guidance with the window alive: the cloud drawn within a budget, one decision in every panel, a burst of
decisions drawn once, the OpenIGTLink switch live while guidance runs (pytest-qt, offscreen)."""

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


def test_a_burst_of_decisions_is_drawn_once_into_every_panel(qtbot, study):
    view = GuideView(study)
    qtbot.addWidget(view)
    view.resize(1280, 800)
    view.show()
    qtbot.waitExposed(view)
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
