"""Helpers the GUI tests share (imported by name: pytest puts this folder on sys.path)."""

from __future__ import annotations

from usdemo.acquire.rig import simulated_config

START_TIMEOUT_MS = 60_000  # building a simulated rig takes ~1 s, much more when other work shares the CPU


def small_rig(**simulation):
    """160x120 at 30 fps and a 30 s demonstration: cheap, so tests time the behaviour, not rendering."""
    simulation.setdefault("demonstration_s", 30.0)
    return simulated_config(video_size=(160, 120), video_fps=30.0, imu_hz=100.0, ft_hz=500.0, **simulation)


def wait_running(qtbot, tab) -> None:
    qtbot.waitUntil(lambda: tab.session.state != "starting", timeout=START_TIMEOUT_MS)
    assert tab.session.state == "running", tab.session.error


def wait_ready(qtbot, tab, timeout=20_000) -> None:
    """Until Record may be pressed with every device receiving, as a sonographer waits for
    the lights (pressed earlier, the tab rightly asks whether to record without them)."""
    qtbot.waitUntil(lambda: tab.panel.record_button.isEnabled() and not tab.session.problems(), timeout=timeout)


def wait_recording(qtbot, tab, timeout=30_000) -> None:
    qtbot.waitUntil(lambda: tab.session.recorder is not None and tab.session.recorder.state == "recording",
                    timeout=timeout)
    qtbot.waitUntil(lambda: tab.panel.state == "recording", timeout=5_000)


def wait_stopped(qtbot, tab, timeout=30_000) -> None:
    qtbot.waitUntil(lambda: tab.session.recorder is None and tab.session.last_status is not None, timeout=timeout)
