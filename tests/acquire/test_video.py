"""UvcCapture: configuration read-back, ROI, drop detection, reconnect, file replay."""

from __future__ import annotations

import threading
import time

import cv2
import numpy as np
import pytest

from test_video_standins import StandInDemo, StandInPhantom, decode_ms
from usdemo.acquire.device import DeviceStats, Sample
from usdemo.acquire.video import (
    FrameGapDetector,
    RoiControl,
    SampleQueue,
    UvcCapture,
    configure_capture,
    fourcc_text,
)
from usdemo.errors import ConfigError, DeviceError
from usdemo.sim.devices.video import write_video_file


# -- a scripted capture card ---------------------------------------------------------
class FakeCard:
    """A card behind cv2.VideoCapture's interface, driven by a script of POS_MSEC values.

    ``None`` in the script unplugs the card: grab() fails and the next ``absent_opens``
    open attempts find nothing. ``honour=False`` makes it fall back like a Magewell that
    ignores the requested mode. ``resize_after_replug`` changes its frame size.
    """

    def __init__(self, script, size=(64, 48), honour=True, absent_opens=2, resize_after_replug=None, pace_s=0.0):
        self.script = list(script)
        self.size = size
        self.honour = honour
        self.absent_opens = absent_opens
        self.absent = 0
        self.resize_after_replug = resize_after_replug
        self.opens = 0
        self.props = {}
        self.lock = threading.Lock()
        self.pace_s = pace_s  # seconds each grab() takes, like a card waiting for its next frame
        self.hang = None  # an Event: at the end of the script, grab() waits for it (a card with no new frame)

    def handle(self):
        with self.lock:
            if self.absent > 0:
                self.absent -= 1
                return None
            self.opens += 1
            return _FakeHandle(self)


class _FakeHandle:
    def __init__(self, card):
        self.card = card
        self.pos = 0.0
        self.open = True
        self.props = {cv2.CAP_PROP_FOURCC: cv2.VideoWriter_fourcc(*"YUYV"), cv2.CAP_PROP_FRAME_WIDTH: card.size[0],
                      cv2.CAP_PROP_FRAME_HEIGHT: card.size[1], cv2.CAP_PROP_FPS: 30.0}

    def isOpened(self):
        return self.open

    def set(self, prop, value):
        if self.card.honour and prop in self.props:
            self.props[prop] = value
            if prop == cv2.CAP_PROP_FRAME_WIDTH:
                self.card.size = (int(value), self.card.size[1])
            if prop == cv2.CAP_PROP_FRAME_HEIGHT:
                self.card.size = (self.card.size[0], int(value))
            return True
        return False

    def get(self, prop):
        if prop == cv2.CAP_PROP_POS_MSEC:
            return self.pos
        return float(self.props.get(prop, 0.0))

    def grab(self):
        card = self.card
        if card.pace_s:
            time.sleep(card.pace_s)
        with card.lock:
            if not card.script:
                hang = card.hang
                if hang is None:
                    time.sleep(0.002)
                    return False
        if not card.script:
            hang.wait(5.0)
            return False
        with card.lock:
            t = card.script.pop(0)
            if t is None:
                card.absent = card.absent_opens
                if card.resize_after_replug:
                    card.size = card.resize_after_replug
                self.open = False
                return False
        self.pos = t
        return True

    def retrieve(self):
        w, h = self.card.size
        frame = np.zeros((h, w, 3), np.uint8)
        frame[..., 2] = 200  # BGR red
        frame[0, 0] = (1, 2, 3)
        return True, frame

    def read(self):
        return (self.retrieve() if self.grab() else (False, None))

    def release(self):
        self.open = False

    def getBackendName(self):
        return "V4L2"


class ScriptedUvc(UvcCapture):
    def __init__(self, card, **kw):
        self.card = card
        kw.setdefault("retry_s", 0.01)
        super().__init__(0, **kw)

    def _make_capture(self, target, api):
        return self.card.handle()


def _collect(dev, n, timeout_s=10.0):
    out, deadline = [], time.monotonic() + timeout_s
    while len(out) < n and time.monotonic() < deadline:
        out += dev.read(0.05)
    return out


def ms_series(n, fps=60.0, start=1000.0, skip=()):
    return [start + k * 1000.0 / fps for k in range(n) if k not in skip]


# -- configuration -------------------------------------------------------------------
def test_configure_reads_back_without_warnings_when_honoured():
    card = FakeCard([], honour=True)
    got = configure_capture(card.handle(), "MJPG", (1920, 1080), 60.0)
    assert got == ("MJPG", (1920, 1080), 60.0, [])


def test_configure_warns_on_every_fallback():
    card = FakeCard([], size=(640, 480), honour=False)
    fourcc, size, fps, warnings = configure_capture(card.handle(), "MJPG", (1920, 1080), 60.0)
    assert (fourcc, size, fps) == ("YUYV", (640, 480), 30.0)
    text = " ".join(warnings)
    assert "MJPG" in text and "YUYV" in text and "1920x1080" in text and "640x480" in text and "30" in text
    assert "v4l2-ctl" in text


def test_configure_rejects_bad_fourcc():
    with pytest.raises(ConfigError, match="four characters"):
        configure_capture(FakeCard([]).handle(), "MJPEG", None, None)


def test_fourcc_text():
    assert fourcc_text(cv2.VideoWriter_fourcc(*"MJPG")) == "MJPG"
    assert fourcc_text(0) == ""
    assert fourcc_text(0x01020304).startswith("0x")


# -- ROI -----------------------------------------------------------------------------
def test_roi_live_edit_and_hold_for_recording():
    roi = RoiControl((0, 0, 10, 8))
    roi.bind((48, 64))
    frame = np.arange(48 * 64 * 3, dtype=np.uint8).reshape(48, 64, 3)
    assert roi.apply(frame).shape == (8, 10, 3)
    assert roi.set((4, 2, 20, 10)) is True
    assert roi.shape() == (10, 20, 3)
    assert np.array_equal(roi.apply(frame), frame[2:12, 4:24])
    roi.hold()
    assert roi.set(None) is False  # refused for now, kept for after the recording
    assert roi.current == (4, 2, 20, 10) and roi.has_pending and roi.pending is None
    assert roi.apply(frame).shape == (10, 20, 3)
    assert roi.release() is None
    assert roi.shape() == (48, 64, 3)


def test_roi_pending_is_reported():
    roi = RoiControl()
    roi.bind((48, 64))
    roi.hold()
    roi.set((1, 1, 5, 5))
    assert roi.pending == (1, 1, 5, 5) and roi.current is None and roi.held
    assert roi.release() == (1, 1, 5, 5)
    assert not roi.has_pending and not roi.held


@pytest.mark.parametrize("bad", [(0, 0, 0, 5), (-1, 0, 5, 5), (1, 2, 3), ("a", 0, 1, 1)])
def test_roi_invalid_values(bad):
    with pytest.raises(ConfigError, match=r"^ROI .* (is invalid|is not four integers)"):
        RoiControl(bad)


def test_roi_outside_frame():
    roi = RoiControl()
    roi.bind((48, 64))
    with pytest.raises(ConfigError, match="does not fit"):
        roi.set((60, 0, 10, 10))
    with pytest.raises(ConfigError, match="does not fit"):
        RoiControl((0, 40, 10, 10)).bind((48, 64))


# -- drop detection and buffering ----------------------------------------------------
def test_gap_detector_counts_lost_frames():
    det = FrameGapDetector(60.0)
    times = [k / 60.0 for k in range(40) if k not in (10, 20, 21, 22)]
    lost = [det.update(t) for t in times]
    assert sum(lost) == 4
    assert not det.rate_mismatch


def test_gap_detector_trusts_measured_rate_over_reported():
    det = FrameGapDetector(60.0)  # reports 60, delivers 30: no false drop per frame
    lost = sum(det.update(k / 30.0) for k in range(60))
    assert lost == 0 and det.rate_mismatch
    assert det.period_s == pytest.approx(1 / 30.0)
    assert det.update(61 / 30.0) == 1


def test_gap_detector_without_nominal_rate():
    det = FrameGapDetector(None)
    assert sum(det.update(k / 25.0) for k in range(20) if k != 15) == 1


def test_sample_queue_discards_oldest_and_counts():
    stats = DeviceStats()
    q = SampleQueue(stats, max_bytes=1000)
    for i in range(5):
        q.put(Sample(np.zeros(300, np.uint8), recv_ns=i, seq=i))
    got = q.get_all(0.0)
    assert [s.seq for s in got] == [2, 3, 4]
    assert stats.dropped == 2 and "discarded" in stats.last_error
    t = time.monotonic()
    assert q.get_all(0.05) == [] and time.monotonic() - t >= 0.04


# -- a live card (scripted) ----------------------------------------------------------
def test_live_card_streams_and_counts_drops():
    card = FakeCard(ms_series(61, skip=(20, 40, 41)), honour=True)
    dev = ScriptedUvc(card, size=(64, 48), fps=60.0)
    info = dev.open()
    assert info.shape == (48, 64, 3) and info.device_clock == "ms_monotonic" and info.warnings == []
    assert info.nominal_rate_hz == 60.0 and info.source == "uvc:/dev/video0"
    dev.start()
    got = _collect(dev, 57)
    dev.stop()
    assert len(got) == 57  # 61 scripted, 3 skipped, 1 used by open() to learn the frame size
    assert [s.seq for s in got] == list(range(57))
    assert all(s.data.shape == info.shape and s.data.dtype == np.uint8 for s in got)
    assert tuple(got[0].data[0, 0]) == (3, 2, 1) and got[0].data[5, 5, 0] == 200  # BGR -> RGB
    assert np.all(np.diff([s.recv_ns for s in got]) >= 0)
    assert dev.stats.dropped == 3 and dev.stats.gaps == 2 and dev.stats.received == 57
    dev.close()
    dev.close()


def test_live_card_fallback_is_reported():
    card = FakeCard(ms_series(5), size=(640, 480), honour=False)
    dev = ScriptedUvc(card, fourcc="MJPG", size=(1920, 1080), fps=60.0)
    info = dev.open()
    assert info.shape == (480, 640, 3) and info.extra["fourcc"] == "YUYV"
    assert any("fell back" in w for w in info.warnings)
    dev.close()


def test_unplug_and_replug_is_counted_and_recovered():
    script = ms_series(20) + [None] + ms_series(20, start=1000.0 + 30 * 1000 / 60.0)
    card = FakeCard(script, absent_opens=3)
    card.hang = threading.Event()
    dev = ScriptedUvc(card, size=(64, 48), fps=60.0)
    dev.open()
    dev.start()
    got = _collect(dev, 39)
    assert dev.stats.reconnects == 1 and dev.stats.connected and dev.stats.last_error == ""
    card.hang.set()
    dev.stop()
    assert len(got) == 39
    # frames 20..29 came while the card was unplugged
    assert dev.stats.dropped == 10 and dev.stats.gaps == 1
    assert card.opens == 2  # open(), then the re-open once the card is back
    dev.close()


def test_frame_size_change_after_replug_is_an_error():
    script = ms_series(10) + [None] + ms_series(10, start=2000.0)
    card = FakeCard(script, absent_opens=1, honour=False, resize_after_replug=(32, 24))
    dev = ScriptedUvc(card, size=(64, 48), fps=30.0)
    dev.open()
    dev.start()
    got = []
    with pytest.raises(DeviceError, match="came back with 32x24"):
        deadline = time.monotonic() + 5
        while time.monotonic() < deadline:
            got += dev.read(0.05)
    assert len(got) == 9
    dev.close()


def test_roi_changes_live_then_holds_during_recording():
    card = FakeCard(ms_series(5000), pace_s=0.001)
    dev = ScriptedUvc(card, size=(64, 48), fps=60.0, roi=(0, 0, 32, 24))
    info = dev.open()
    assert info.shape == (24, 32, 3)
    dev.start()
    assert {s.data.shape for s in _collect(dev, 5)} == {(24, 32, 3)}
    assert dev.set_roi((8, 8, 16, 16)) is True
    assert info.shape == (16, 16, 3)
    time.sleep(0.02)
    dev.read(0.0)
    assert {s.data.shape for s in _collect(dev, 5)} == {(16, 16, 3)}
    dev.hold_roi()
    assert dev.set_roi(None) is False
    assert dev.roi_control.held and dev.roi_control.has_pending and dev.roi == (8, 8, 16, 16)
    assert {s.data.shape for s in _collect(dev, 5)} == {(16, 16, 3)}
    dev.release_roi()
    assert info.shape == (48, 64, 3)
    time.sleep(0.02)
    dev.read(0.0)
    assert {s.data.shape for s in _collect(dev, 5)} == {(48, 64, 3)}
    with pytest.raises(ConfigError, match="does not fit in the 64x48 frame"):
        dev.set_roi((0, 0, 100, 10))
    dev.close()


def test_missing_card_is_a_device_error():
    dev = ScriptedUvc(FakeCard([], absent_opens=5))
    dev.card.absent = 5
    with pytest.raises(DeviceError, match="cannot open uvc:/dev/video0"):
        dev.open()


def test_card_without_signal_is_a_device_error():
    with pytest.raises(DeviceError, match="gives no frames"):
        ScriptedUvc(FakeCard([])).open()


# -- sources and files ---------------------------------------------------------------
def test_bad_sources_and_backends(tmp_path):
    with pytest.raises(ConfigError, match="neither a device"):
        UvcCapture(str(tmp_path / "missing.avi"))
    with pytest.raises(ConfigError, match="unknown video backend"):
        UvcCapture(0, backend="gstreamer")
    junk = tmp_path / "junk.avi"
    junk.write_bytes(b"not a video" * 100)
    with pytest.raises(DeviceError, match="FFmpeg cannot read this file"):
        UvcCapture(str(junk)).open()


@pytest.fixture(scope="module")
def replay_file(tmp_path_factory):
    path = tmp_path_factory.mktemp("video") / "scan.avi"
    n = write_video_file(str(path), StandInDemo(), StandInPhantom(), size=(160, 120), fps=60.0,
                         duration_s=0.5, fourcc="MJPG")
    assert n == 30
    return str(path)


def test_file_replay_gives_every_frame_with_its_time(replay_file):
    dev = UvcCapture(replay_file, pace=False)
    info = dev.open()
    assert info.shape == (120, 160, 3) and info.device_clock == "ms_pts" and info.nominal_rate_hz == 60.0
    assert info.extra["fourcc"] == "MJPG" and info.source == f"file:{replay_file}"
    dev.start()
    got = _collect(dev, 30)
    assert dev.finished.wait(5)
    assert dev.read(0.05) == []
    dev.stop()
    assert len(got) == 30 and [s.seq for s in got] == list(range(30))
    assert [s.device_t for s in got] == pytest.approx([k * 1000 / 60 for k in range(30)])
    # each frame shows the demonstration at its presentation time
    assert [decode_ms(s.data) for s in got] == [round(k * 1000 / 60) for k in range(30)]
    assert got[0].data[100, 150, 0] > 200 and got[0].data[100, 150, 2] < 50  # red ramp: RGB order
    assert dev.stats.dropped == 0 and not dev.stats.connected and "end of" in dev.stats.last_error
    dev.close()
    dev.close()


def test_file_replay_paced_and_cropped(replay_file):
    dev = UvcCapture(replay_file, pace=True, roi=(0, 60, 80, 40))
    assert dev.open().shape == (40, 80, 3)
    t0 = time.monotonic()
    dev.start()
    got = _collect(dev, 30)
    elapsed = time.monotonic() - t0
    dev.close()
    assert len(got) == 30 and {s.data.shape for s in got} == {(40, 80, 3)}
    assert elapsed >= 29 / 60 * 0.95  # paced: never faster than the file's own rate
    span_ms = (got[-1].recv_ns - got[0].recv_ns) / 1e6
    assert span_ms >= (got[-1].device_t - got[0].device_t) - 1.0


def test_file_loop_keeps_device_time_increasing(replay_file):
    dev = UvcCapture(replay_file, pace=False, loop=True)
    dev.open()
    dev.start()
    got = _collect(dev, 75)
    dev.close()
    t = np.array([s.device_t for s in got[:75]])
    assert np.allclose(np.diff(t), 1000 / 60, atol=0.01)
    assert dev.stats.dropped == 0


def test_file_restart_after_end_replays(replay_file):
    dev = UvcCapture(replay_file, pace=False)
    dev.open()
    dev.start()
    first = _collect(dev, 30)
    assert dev.finished.wait(5)
    dev.stop()
    dev.start()
    again = _collect(dev, 30)
    dev.close()
    assert len(again) == 30 and again[0].device_t > first[-1].device_t
    assert decode_ms(again[0].data) == 0
