"""SimVideoSource: real-time frames of the scan, their truth, latency and faults."""

from __future__ import annotations

import time

import numpy as np
import pytest

from test_video_standins import StandInDemo, StandInPhantom, decode_ms
from usdemo.errors import ConfigError
from usdemo.sim.devices.faults import Faults
from usdemo.sim.devices.scan import SimulatedScan
from usdemo.sim.devices.video import FrameRenderer, SimVideoSource, run_twin, write_video_file

SIZE = (160, 120)


def _stream(src, seconds, until=None, timeout_s=30.0):
    """Frames for ``seconds``, or, given ``until``, until ``until(frames)`` holds (a
    condition, with a generous deadline: a busy machine only makes it take longer)."""
    src.open()
    src.start()
    got, deadline = [], time.monotonic() + (timeout_s if until else seconds)
    while time.monotonic() < deadline and not (until and until(got)):
        got += src.read(0.05)
    src.stop()
    got += src.read(0.0)
    if until:
        assert until(got), f"condition not reached in {timeout_s} s ({len(got)} frames)"
    return got


class RenderClock:
    """Stands in for the renderer's perf_counter: time passes only when a stand-in phantom
    says its render took so long. Render budgets are then decided on known costs, not on
    how busy the machine is."""

    def __init__(self):
        self.now_s = 1000.0

    def advance_ms(self, ms: float) -> None:
        self.now_s += ms / 1e3

    def perf_counter(self) -> float:
        return self.now_s

    def __getattr__(self, name):  # everything else (monotonic_ns, sleep...) is the real clock
        return getattr(time, name)


@pytest.fixture
def render_clock(monkeypatch):
    from usdemo.sim.devices import video

    clock = RenderClock()
    monkeypatch.setattr(video, "time", clock)
    return clock


def _scan_ms(scan, host_ns):
    return round(float(scan.scan_time_s(host_ns)) * 1000)


def test_frames_show_the_scan_at_their_true_time():
    scan = SimulatedScan(StandInDemo())
    src = SimVideoSource(scan, StandInPhantom(), size=SIZE, fps=60.0)
    got = _stream(src, 0.6, until=lambda g: len(g) >= 20)
    info = src.info
    assert info.shape == (120, 160, 3) and info.device_clock == "ms_monotonic" and info.nominal_rate_hz == 60.0
    assert len(got) >= 5
    true = np.array([src.true_ns(s) for s in got])
    k = np.round((true - scan.t0_ns) * 60.0 / 1e9).astype(int)
    assert np.array_equal(true, src.frame_time_ns(k))  # exact: on the frame grid
    assert np.all(np.diff(k) >= 1)
    assert [decode_ms(s.data) for s in got] == [_scan_ms(scan, t) for t in true]
    stamp_ns = np.array([s.device_t for s in got]) * 1e6
    assert np.all(stamp_ns - true >= -1e3) and np.all(stamp_ns - true <= 0.1e6 + 1e3)  # jitter only
    recv = np.array([s.recv_ns for s in got])
    assert np.all(recv >= stamp_ns - 1e3) and np.all(np.diff(recv) > 0)
    assert [s.seq for s in got] == list(range(len(got)))
    assert src.stats.received == len(got)
    src.close()
    src.close()


def test_latency_shifts_the_stamps_not_the_picture():
    scan = SimulatedScan(StandInDemo())
    src = SimVideoSource(scan, StandInPhantom(), size=SIZE, fps=60.0, latency_ms=45.0, stamp_jitter_ms=0.0)
    got = _stream(src, 0.4, until=lambda g: len(g) >= 10)
    for s in got:
        shown_ns = scan.t0_ns + decode_ms(s.data) * 1_000_000
        assert abs(s.device_t * 1e6 - shown_ns - 45e6) <= 0.6e6  # decode resolution is 1 ms
        assert src.true_ns(s) == pytest.approx(s.device_t * 1e6 - 45e6, abs=2e3)
        assert s.recv_ns >= s.device_t * 1e6 - 1e3


def test_clock_offset_drift_and_delay_keep_truth_exact():
    scan = SimulatedScan(StandInDemo())
    faults = Faults(clock_offset_s=2.5, drift_ppm=80.0, delay_min_ms=1.0, delay_max_ms=4.0, seed=3)
    src = SimVideoSource(scan, StandInPhantom(), size=SIZE, fps=60.0, faults=faults)
    got = _stream(src, 0.4, until=lambda g: len(g) >= 10)
    for s in got:
        t = src.true_ns(s)
        assert decode_ms(s.data) == _scan_ms(scan, t)
        assert s.device_t * 1e6 - t == pytest.approx(2.5e9, rel=1e-3)
        assert s.recv_ns - t >= 1e6  # at least the minimum transport delay (no upper bound: load)


@pytest.mark.parametrize("loss_rate", [0.25, 0.85])
def test_lost_frames_are_counted_as_dropped(loss_rate):
    """Exactly, from the card's frame sequence: at 85 % loss fewer than a fifth of the
    intervals are one period long, where an estimate from frame times would take the
    rate for a lower one and stop counting."""
    scan = SimulatedScan(StandInDemo())
    src = SimVideoSource(scan, StandInPhantom(), size=SIZE, fps=60.0, faults=Faults(loss_rate=loss_rate, seed=5))
    got = _stream(src, 1.0, until=lambda g: len(g) >= 20)
    k = np.round((np.array([src.true_ns(s) for s in got]) - scan.t0_ns) * 60 / 1e9).astype(int)
    missing = int(np.sum(np.diff(k) - 1))
    assert missing > 0
    assert src.stats.dropped == missing


def test_unplug_and_replug():
    scan = SimulatedScan(StandInDemo(), t0_ns=time.monotonic_ns())
    src = SimVideoSource(scan, StandInPhantom(), size=SIZE, fps=60.0,
                         faults=Faults(disconnect_at_s=0.3, reconnect_after_s=0.25))
    # read until frames from after the replug (scan time 0.55 s) have come, however long that takes
    got = _stream(src, 0.9, until=lambda g: bool(g) and src.true_ns(g[-1]) > scan.t0_ns + 700_000_000)
    assert src.stats.reconnects == 1 and src.stats.connected
    k = np.round((np.array([src.true_ns(s) for s in got]) - scan.t0_ns) * 60 / 1e9).astype(int)
    assert np.max(np.diff(k)) >= 14  # about 0.25 s of frames missing
    assert src.stats.dropped == int(np.sum(np.diff(k) - 1))


def test_roi_and_internal_render_size():
    scan = SimulatedScan(StandInDemo())
    src = SimVideoSource(scan, StandInPhantom(), size=(320, 240), render_size=SIZE, fps=30.0, roi=(0, 0, 320, 120))
    info = src.open()
    assert info.shape == (120, 320, 3) and info.extra["render_size"] == [160, 120]
    got = _stream(src, 0.3)
    assert got and {s.data.shape for s in got} == {(120, 320, 3)}
    assert all(decode_ms(s.data) == _scan_ms(scan, src.true_ns(s)) for s in got)
    src.close()


def test_restart_continues_on_the_grid():
    scan = SimulatedScan(StandInDemo())
    src = SimVideoSource(scan, StandInPhantom(), size=SIZE, fps=60.0)
    first = _stream(src, 0.2)
    second = _stream(src, 0.2)
    assert first and second
    assert src.true_ns(second[0]) > src.true_ns(first[-1])
    assert second[0].seq == first[-1].seq + 1
    assert src.stats.dropped <= src.overruns  # a pause by stop() is not a drop


def test_bad_settings():
    scan = SimulatedScan(StandInDemo())
    with pytest.raises(ConfigError, match="rate 0 fps must be positive"):
        SimVideoSource(scan, StandInPhantom(), fps=0)
    with pytest.raises(ConfigError, match=r"stamp jitter .* must lie in"):
        SimVideoSource(scan, StandInPhantom(), fps=60, stamp_jitter_ms=10.0)
    with pytest.raises(ConfigError, match="does not fit"):
        SimVideoSource(scan, StandInPhantom(), size=SIZE, roi=(0, 0, 200, 10)).open()


def test_slow_renderer_is_warned_about():
    class Slow(StandInPhantom):
        def render(self, *a, **kw):
            time.sleep(0.03)
            return super().render(*a, **kw)

    src = SimVideoSource(SimulatedScan(StandInDemo()), Slow(), size=SIZE, fps=60.0)
    assert any("too slow" in w for w in src.open().warnings)


def test_write_video_file_errors(tmp_path):
    demo = StandInDemo()
    with pytest.raises(ConfigError, match="four characters"):
        write_video_file(str(tmp_path / "a.avi"), demo, StandInPhantom(), fourcc="MJPEG")
    with pytest.raises(ConfigError, match="positive"):
        write_video_file(str(tmp_path / "a.avi"), demo, StandInPhantom(), duration_s=0)
    with pytest.raises(ConfigError, match="cannot write"):
        write_video_file(str(tmp_path / "missing-dir" / "a.avi"), demo, StandInPhantom(), duration_s=0.1)


def test_run_twin_writes_a_replayable_file(tmp_path):
    lines = []
    path = tmp_path / "twin.avi"
    n = run_twin(str(path), SimulatedScan(StandInDemo(2.0)), StandInPhantom(), size=SIZE, fps=30.0,
                 duration_s=0.2, print_fn=lines.append)
    assert n == 6 and path.stat().st_size > 0
    assert str(path) in lines[0] and "UvcCapture" in lines[-1]


def test_render_size_is_chosen_to_fit_the_frame_period(render_clock):
    class SlowAtFullSize(StandInPhantom):  # 40 ms at 160x120, 1 ms below (on the render clock)
        def render(self, quat, wrench, offset_mm, size, frame_index=0, time_s=None):
            render_clock.advance_ms(40.0 if size == (120, 160) else 1.0)
            return super().render(quat, wrench, offset_mm, size, frame_index, time_s)

    src = SimVideoSource(SimulatedScan(StandInDemo()), SlowAtFullSize(), size=SIZE, fps=60.0)
    info = src.open()  # budget: half of 16.7 ms
    assert info.extra["render_size"] == [80, 60] and info.warnings == []
    got = _stream(src, 0.3)
    assert got and {s.data.shape for s in got} == {(120, 160, 3)}
    src.close()


def test_renderer_resizes():
    r = FrameRenderer(StandInPhantom(), (320, 240), (160, 120))
    img = r.render(StandInDemo().state_at(np.array([1.5])), 0)
    assert img.shape == (240, 320, 3) and decode_ms(img) == 1500


def test_render_size_steps_down_when_rendering_gets_slower(render_clock):
    class SlowsDown(StandInPhantom):  # 2 ms while fit() times it, then 20 ms at full size
        slow = False

        def render(self, quat, wrench, offset_mm, size, frame_index=0, time_s=None):
            render_clock.advance_ms(20.0 if self.slow and size == (120, 160) else 2.0)
            return super().render(quat, wrench, offset_mm, size, frame_index, time_s)

    phantom = SlowsDown()
    r = FrameRenderer(phantom, SIZE)
    scan = SimulatedScan(StandInDemo())
    from usdemo.sim.devices.video import sample_states

    r.fit(sample_states(scan), budget_ms=8.0)
    assert r.render_size == SIZE
    phantom.slow = True
    for k in range(40):
        img = r.render(scan.state_at_host(np.array([scan.t0_ns])), k, 0.0)
    assert r.render_size == (80, 60) and r.downshifts == 1 and img.shape == (120, 160, 3)
