"""The rig streams only while the Acquire tab is shown or a recording is on."""

from PySide6.QtCore import Qt

from gui_helpers import wait_ready, small_rig, wait_recording, wait_running
from usdemo.gui.main_window import MainWindow
from usdemo.recording import Recording


def open_window(qtbot, study):
    window = MainWindow(study, small_rig())
    qtbot.addWidget(window)
    window.show()
    wait_running(qtbot, window.acquire)
    return window


def test_devices_stop_on_another_tab_and_start_again_on_acquire(qtbot, study):
    window = open_window(qtbot, study)
    session = window.acquire.session
    window.show_tab("annotate")
    qtbot.waitUntil(lambda: session.state == "paused" and not session.busy, timeout=20_000)
    assert session.acquisition is None and session.rig is None  # devices and simulated twins closed
    qtbot.waitUntil(lambda: "devices stopped while the Annotate tab is shown" in window.statusBar().currentMessage(),
                    timeout=5_000)
    assert all(h.word == "PAUSED" for h in session.snapshot().health.values())
    window.show_tab("model")  # from one other tab to another: still stopped
    assert session.state == "paused"
    window.show_tab("acquire")
    wait_running(qtbot, window.acquire)
    qtbot.waitUntil(lambda: session.latest_frame() is not None, timeout=20_000)
    window.close()


def test_a_recording_goes_on_whatever_tab_is_shown(qtbot, study):
    window = open_window(qtbot, study)
    tab = window.acquire
    tab.panel.subject.setText("S04")
    wait_ready(qtbot, tab, timeout=10_000)
    qtbot.mouseClick(tab.panel.record_button, Qt.LeftButton)
    wait_recording(qtbot, tab)
    rec = tab.session.recorder
    window.show_tab("annotate")
    assert "the recording goes on while the Annotate tab is shown" in window.statusBar().currentMessage()
    before = rec.status().streams["ft"].written
    qtbot.waitUntil(lambda: rec.status().streams["ft"].written > before + 100, timeout=20_000)
    assert tab.session.state == "running" and rec.state == "recording"
    tab.session.stop_recording()
    # once the recording has ended, nothing needs the devices: they stop
    qtbot.waitUntil(lambda: tab.session.state == "paused" and not tab.session.busy, timeout=30_000)
    with Recording.open(rec.path) as r:
        assert r.complete and len(r.stream("ft")) > before
    window.close()


def test_live_guidance_keeps_the_devices_running_across_tab_switches(qtbot, study):
    from usdemo.gui.model.guide_view import LIVE_GUIDANCE

    window = open_window(qtbot, study)
    session = window.acquire.session
    window.show_tab("model")
    qtbot.waitUntil(lambda: session.state == "paused" and not session.busy, timeout=20_000)
    session.set_needed(True, by=LIVE_GUIDANCE)  # what the Model tab does when live guidance starts
    wait_running(qtbot, window.acquire)
    window.show_tab("acquire")
    window.show_tab("model")  # the Acquire tab no longer needs them; live guidance still does
    qtbot.waitUntil(lambda: not session.busy, timeout=20_000)
    assert session.state == "running" and session.needed_by == {LIVE_GUIDANCE}
    session.set_needed(False, "after live guidance; they start again on the Acquire tab", by=LIVE_GUIDANCE)
    qtbot.waitUntil(lambda: session.state == "paused" and not session.busy, timeout=20_000)
    qtbot.waitUntil(lambda: "devices stopped after live guidance" in window.statusBar().currentMessage(), timeout=5_000)
    window.show_tab("acquire")
    wait_running(qtbot, window.acquire)
    window.close()
