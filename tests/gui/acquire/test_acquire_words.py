"""What the Acquire tab says, in words a sonographer follows, and only when it is true."""

import re

import pytest
from PySide6.QtCore import Qt

from gui_helpers import small_rig, wait_recording, wait_stopped
from usdemo.acquire.session import RATE_AFTER_S


def test_stop_after_a_clean_recording_is_no_drop_alarm_and_the_words_are_plain(qtbot, make_tab):
    # The video twin loses frames before the recording (the session counts them), then none.
    tab = make_tab(small_rig(faults_video={"loss_rate": 0.3}))
    video, panel = tab.devices.rows["video"], tab.panel
    acq = tab.session.acquisition
    qtbot.waitUntil(lambda: acq.status()["video"].dropped >= 3, timeout=30_000)
    tab.session.rig.devices["video"].faults.loss_rate = 0.0
    panel.subject.setText("S05")
    qtbot.waitUntil(panel.record_button.isEnabled, timeout=10_000)
    qtbot.mouseClick(panel.record_button, Qt.LeftButton)
    wait_recording(qtbot, tab)
    rec = tab.session.recorder
    # while recording, losses are the recording's own: none so far
    qtbot.waitUntil(lambda: "in this recording" in video.detail.text() or "none lost" in video.detail.text(),
                    timeout=5_000)
    qtbot.waitUntil(lambda: rec.elapsed_s() > RATE_AFTER_S + 0.3 and "min" in panel.time_left.text(), timeout=20_000)
    assert panel.size.text().endswith("MB") and panel.time_left.text().startswith(("about", "under"))
    qtbot.mouseClick(panel.stop_button, Qt.LeftButton)
    wait_stopped(qtbot, tab)
    recording_lost = tab.session.last_status.streams["video"].dropped
    # The first status refresh after Stop (the one that sets the panel idle) shows the session's
    # counters again: more than the recording's 0, but nothing new, so no DROPPING.
    qtbot.waitUntil(lambda: panel.state == "idle", timeout=5_000)
    if recording_lost:  # the twin itself fell behind (a loaded machine): then amber is the truth
        pytest.skip(f"the video twin lost {recording_lost} frames during the recording on this loaded machine")
    assert video.word.text() != "DROPPING" and video.light.level == "ok"
    assert re.search(r"lost \d+ frames? since connected", video.detail.text()), video.detail.text()
    if all(row.light.level == "ok" for row in tab.devices.rows.values()):
        assert tab.devices.summary.text().endswith("all devices OK")
    # the precise figures are in the card's tooltip, not on it
    assert "by the device or its link" in video.toolTip() and "ppm" in video.toolTip()
    assert "ppm" not in video.detail.text() and "clock" not in video.detail.text()
    assert panel.size.text().startswith("last: ") and "min" in panel.time_left.text()
