"""The region of interest edited on the live video reaches the recorder (the file's frame shape)."""

from PySide6.QtCore import Qt

from gui_helpers import wait_ready, small_rig, wait_recording, wait_stopped
from usdemo.recording import Recording


def drag_roi(tab, x, y, w, h):
    """What a mouse drag of the rectangle and its corner ends in: a finished region change."""
    roi = tab.video.roi
    roi.setPos((x, y), update=False, finish=False)
    roi.setSize((w, h), finish=True)


def record_briefly(qtbot, tab, subject="S02"):
    tab.panel.subject.setText(subject)
    wait_ready(qtbot, tab, timeout=10_000)
    qtbot.mouseClick(tab.panel.record_button, Qt.LeftButton)
    wait_recording(qtbot, tab)
    qtbot.waitUntil(lambda: tab.session.recorder.status().streams["video"].written > 5, timeout=20_000)


def test_roi_edit_reaches_the_recorded_frames(qtbot, make_tab):
    tab = make_tab()
    qtbot.waitUntil(lambda: tab.video.frame_hw == (120, 160), timeout=20_000)
    drag_roi(tab, 20, 10, 100, 80)
    assert tab.session.acquisition.roi.current == (20, 10, 100, 80)
    qtbot.waitUntil(lambda: "100×80 at (20, 10)" in tab.roi_label.text(), timeout=5_000)
    record_briefly(qtbot, tab)
    path = tab.session.recorder.path
    qtbot.mouseClick(tab.panel.stop_button, Qt.LeftButton)
    wait_stopped(qtbot, tab)
    with Recording.open(path) as rec:
        assert rec.frame_shape == (80, 100)
        assert rec.frame(0).shape == (80, 100, 3)


def test_an_edit_during_a_recording_waits_for_its_end(qtbot, make_tab):
    tab = make_tab()
    qtbot.waitUntil(lambda: tab.video.frame_hw == (120, 160), timeout=20_000)
    record_briefly(qtbot, tab)
    path = tab.session.recorder.path
    drag_roi(tab, 0, 0, 64, 48)
    assert tab.session.acquisition.roi.current is None  # the recording keeps its frame shape
    assert "pending until the recording ends" in tab.roi_pending.text()
    assert tab.video.recorded.isVisible()  # the region still recorded, dashed
    qtbot.mouseClick(tab.panel.stop_button, Qt.LeftButton)
    wait_stopped(qtbot, tab)
    assert tab.session.acquisition.roi.current == (0, 0, 64, 48)
    qtbot.waitUntil(lambda: tab.roi_pending.text() == "", timeout=5_000)
    assert not tab.video.recorded.isVisible()
    with Recording.open(path) as rec:
        assert rec.frame_shape == (120, 160)


def test_the_rig_files_roi_is_drawn_and_whole_frame_resets_it(qtbot, make_tab):
    cfg = small_rig()
    cfg.devices["video"]["roi"] = [10, 20, 100, 60]
    tab = make_tab(cfg)
    qtbot.waitUntil(lambda: tab.video.frame_hw == (120, 160), timeout=20_000)
    assert tab.session.acquisition.roi.current == (10, 20, 100, 60)
    pos, size = tab.video.roi.pos(), tab.video.roi.size()
    assert (pos.x(), pos.y(), size.x(), size.y()) == (10, 20, 100, 60)
    qtbot.mouseClick(tab.whole_frame_button, Qt.LeftButton)
    assert tab.session.acquisition.roi.current is None
    size = tab.video.roi.size()
    assert (size.x(), size.y()) == (160, 120)
