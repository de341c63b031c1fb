"""The status lights follow the devices: an unplugged twin turns red, its return green again."""

from PySide6.QtCore import Qt
from PySide6.QtWidgets import QMessageBox

from gui_helpers import small_rig, wait_running


def test_lights_follow_twins_that_unplug_and_come_back(qtbot, make_tab):
    # disconnect_at_s is scan time (since the twins started); the tab is up well before.
    unplug = {"disconnect_at_s": 3.0, "reconnect_after_s": 1.5}
    tab = make_tab(small_rig(faults_imu=unplug, faults_ft=unplug))
    imu, ft, video = (tab.devices.rows[n] for n in ("imu", "ft", "video"))
    qtbot.waitUntil(lambda: imu.light.level == "bad" and ft.light.level == "bad", timeout=30_000)
    assert imu.word.text() == ft.word.text() == "DISCONNECTED"
    assert imu.error.text() and ft.error.text()  # the driver's reason, where the user is looking
    assert video.light.level != "bad"  # one device's trouble is that device's
    for row in (imu, ft):
        qtbot.waitUntil(lambda: row.light.level == "ok" and row.word.text() == "OK", timeout=30_000)
    assert tab.session.state == "running"


def test_reconnect_button_reopens_a_device(qtbot, make_tab):
    tab = make_tab()
    ft = tab.devices.rows["ft"]
    qtbot.waitUntil(lambda: ft.button.isEnabled(), timeout=10_000)
    old_worker = tab.session.acquisition.workers["ft"]
    with qtbot.waitSignal(tab.message, timeout=20_000, check_params_cb=lambda lvl, text: "reconnected" in text):
        qtbot.mouseClick(ft.button, Qt.LeftButton)
    assert tab.session.acquisition.workers["ft"] is not old_worker
    qtbot.waitUntil(lambda: ft.word.text() == "OK", timeout=20_000)


def test_a_device_that_cannot_open_is_red_and_the_rest_runs(qtbot, make_tab, monkeypatch):
    cfg = small_rig()
    cfg.devices["imu"] = {"driver": "serial", "port": "/nonexistent/ttyACM9"}
    tab = make_tab(cfg)
    imu = tab.devices.rows["imu"]
    qtbot.waitUntil(lambda: imu.word.text() == "NOT CONNECTED", timeout=10_000)
    assert imu.light.level == "bad" and "ttyACM9" in imu.error.text()
    assert imu.button.text() == "Connect"
    qtbot.waitUntil(lambda: tab.devices.rows["ft"].word.text() == "OK", timeout=20_000)
    assert "did not connect" in tab.banner.text()
    # Recording without the IMU must be a decision: the question is asked, "No" records nothing.
    asked = []
    monkeypatch.setattr(QMessageBox, "question", lambda *a, **k: asked.append(a[2]) or QMessageBox.No)
    tab.panel.subject.setText("S01")
    qtbot.waitUntil(lambda: tab.panel.record_button.isEnabled(), timeout=10_000)
    qtbot.mouseClick(tab.panel.record_button, Qt.LeftButton)
    assert asked and "Probe pose (IMU)" in asked[0]
    assert tab.session.recorder is None


def test_a_rig_that_cannot_start_says_why_and_keeps_the_window(qtbot, make_tab):
    cfg = small_rig(motion="no-such-motion")
    tab = make_tab(cfg, running=False)
    qtbot.waitUntil(lambda: tab.session.state == "failed", timeout=30_000)
    assert "motion" in tab.banner.text()
    qtbot.waitUntil(lambda: tab.devices.rows["video"].word.text() == "NOT RUNNING", timeout=5_000)
    assert not tab.panel.record_button.isEnabled()
    tab.load_rig(small_rig())  # the user picks a working rig: the tab recovers
    wait_running(qtbot, tab)
