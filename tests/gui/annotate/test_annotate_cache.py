"""The Annotate tab's frame cache, decoder process, plots window and timeline colours."""

from __future__ import annotations

import os
import time
from pathlib import Path

import numpy as np
from PySide6.QtCore import QPoint
import pytest

from usdemo.annotate import ABSENT, BAD, GOOD
from usdemo.recording.frame_cache import FrameCache
from usdemo.gui.annotate.timeline import COLOURS, UNDECIDED_COLOUR, lane_pixels
from usdemo.recording import Recording, RecordingWriter

SHAPE = (24, 32)
N_FRAMES = 90


def frame_pattern(i: int) -> np.ndarray:
    """Frame i is recognisable from any pixel: (i, 2i, 255 - i) mod 256."""
    return np.broadcast_to(np.array([i % 256, (2 * i) % 256, (255 - i) % 256], dtype=np.uint8), SHAPE + (3,)).copy()


@pytest.fixture(scope="module")
def numbered(tmp_path_factory) -> Path:
    """3 s: frames that say their index, 200 Hz pose rocking about x, 1 kHz force ramping."""
    path = tmp_path_factory.mktemp("cache") / "numbered.h5"
    with RecordingWriter(path, subject="S1", frame_shape=SHAPE, min_free_bytes=0) as w:
        t_video = (np.arange(N_FRAMES) * 1e9 / 30).astype(np.int64)
        w.append("video", np.stack([frame_pattern(i) for i in range(N_FRAMES)]), t_video)
        t_imu = np.arange(600) / 200.0
        half = np.radians(10.0) * np.sin(2 * np.pi * t_imu / 1.5) / 2  # +-10 degrees of roll
        quat = np.c_[np.cos(half), np.sin(half), 0 * half, 0 * half].astype(np.float32)
        w.append("imu", quat, (t_imu * 1e9).astype(np.int64))
        t_ft = np.arange(3000) / 1000.0
        w.append("ft", np.c_[t_ft, -t_ft, 5 + t_ft, 0 * t_ft, 0 * t_ft, 0 * t_ft].astype(np.float32), (t_ft * 1e9).astype(np.int64))
    return path


def test_cache_prefetches_ahead_in_the_direction_of_travel(numbered):
    cache = FrameCache(Recording.open(numbered), budget_bytes=30 * 24 * 32 * 3, decoder="thread")
    try:
        assert cache.capacity == 30 and cache.ahead == 20 and cache.behind == 5
        cache.request(40, direction=1)
        assert cache.wait_for(40 + cache.ahead) and cache.wait_for(40 - cache.behind)
        assert all(cache.has(i) for i in range(35, 61))
        assert np.array_equal(cache.get(45), frame_pattern(45))
        cache.request(60, direction=-1)  # turning round: now ahead means lower indices
        assert cache.wait_for(60 - cache.ahead)
        assert all(cache.has(i) for i in range(40, 61))
        assert sum(cache.has(i) for i in range(N_FRAMES)) <= cache.capacity
    finally:
        cache.close()


def test_the_frame_on_screen_is_never_evicted(numbered):
    cache = FrameCache(Recording.open(numbered), budget_bytes=10 * 24 * 32 * 3, decoder="thread")
    try:
        cache.request(0)
        assert cache.wait_for(0)
        shown = cache.get(0)
        for start in (30, 60, 80):  # far away: every other slot is reused
            cache.request(start)
            assert cache.wait_for(start)
        assert cache.has(0) and np.array_equal(shown, frame_pattern(0))
        assert cache.get(20) is None  # never asked for: a miss, and get() does not decode it
        assert cache.stats.misses == 1
    finally:
        cache.close()


def test_decoder_process_fills_the_cache_with_the_same_frames(numbered):
    cache = FrameCache(Recording.open(numbered), budget_bytes=40 * 24 * 32 * 3)
    try:
        assert cache.wait_for_process(timeout=60), "the decoder process did not start"
        cache.request(10)
        assert cache.wait_for(10 + cache.ahead)
        assert cache.stats.decoded_in_process > 0
        for i in (10, 11, 10 + cache.ahead):
            assert np.array_equal(cache.get(i), frame_pattern(i))
        windows = []
        cache.on_window = windows.append
        cache.request_window(1.0, 2.0)
        cache.request(11)
        assert cache.wait_for(11 + cache.ahead)
        deadline = time.monotonic() + 30
        while not windows and time.monotonic() < deadline:
            time.sleep(0.01)
        t, force = windows[0].streams["ft"]
        assert 0.99 <= t[0] <= 1.0 and 2.0 <= t[-1] <= 2.01
        assert np.allclose(force[:, 0], t, atol=1e-3)
        shown = cache.get(12)
    finally:
        cache.close()
    # An image still on screen keeps its memory after the cache is gone.
    assert np.array_equal(shown, frame_pattern(12))


def test_window_pose_is_tilt_roll_pitch_in_degrees(numbered):
    cache = FrameCache(Recording.open(numbered), decoder="thread")
    try:
        window, errors = cache._windows.read(0.0, 3.0)
        assert not errors
        t, pose = window.streams["imu"]
        # The probe rocks +-10 degrees about x: that is roll, and as much tilt; no pitch.
        roll = 10.0 * np.sin(2 * np.pi * t / 1.5)
        assert np.allclose(pose[:, 1], roll, atol=0.1) and np.allclose(pose[:, 0], np.abs(roll), atol=0.1)
        assert np.allclose(pose[:, 2], 0.0, atol=1e-3)
    finally:
        cache.close()


def test_lane_pixels_show_each_label_and_mix_dense_ones():
    labels = np.full(100, ABSENT, dtype=np.int8)
    labels[:50], labels[50:75] = GOOD, BAD
    wide = lane_pixels(labels, 200)  # more pixels than frames: every frame shows
    assert tuple(wide[10]) == COLOURS[GOOD] and tuple(wide[120]) == COLOURS[BAD] and tuple(wide[190]) == COLOURS[ABSENT]
    narrow = lane_pixels(labels, 4)  # 25 frames a pixel
    assert tuple(narrow[0]) == COLOURS[GOOD] and tuple(narrow[2]) == COLOURS[BAD]
    one_bad = labels.copy()
    one_bad[3] = BAD
    tinted = lane_pixels(one_bad, 4)[0].astype(int)  # one bad frame among 25 good still shows
    assert tuple(tinted) != COLOURS[GOOD] and abs(tinted - np.array(COLOURS[GOOD])).max() < 20
    assert tuple(lane_pixels(np.full(10, ABSENT), 5, undecided=True)[0]) == UNDECIDED_COLOUR


def test_plots_read_only_the_window_around_the_cursor(qtbot, numbered):
    from usdemo.gui.annotate.plots import SignalPlots

    plots = SignalPlots(window_s=1.0)
    qtbot.addWidget(plots)
    cache = FrameCache(Recording.open(numbered), decoder="thread")
    cache.on_window = lambda window: windows.append(window)
    windows = []
    plots.window_wanted.connect(cache.request_window)
    try:
        plots.reset(3.0, missing=[])
        qtbot.waitUntil(lambda: bool(windows))
        plots.set_window(windows[-1])
        t, _ = windows[-1].streams["ft"]
        assert t[-1] < 1.6  # one second on view, half a second either side: not all 3 s
        plots.set_cursor(2.5)  # off the page: the view pages and asks for that window
        x0, x1 = plots.visible_range()
        assert x0 <= 2.5 <= x1 and x1 - x0 == pytest.approx(1.0, abs=0.05)
        qtbot.waitUntil(lambda: len(windows) >= 2)
        plots.set_window(windows[-1])
        t, _ = windows[-1].streams["ft"]
        assert t[0] > 1.0 and t[0] <= x0 and t[-1] >= min(x1, 2.99)
        assert all(line.value() == 2.5 for line in plots.lines)
    finally:
        cache.close()


def test_after_a_jump_the_prefetch_waits_until_the_frame_is_on_screen(numbered):
    # The frame jumped to is decoded alone; decoding ahead would compete with painting it.
    cache = FrameCache(Recording.open(numbered), budget_bytes=40 * 24 * 32 * 3, decoder="thread",
                       prefetch_after_shown=True, shown_wait_s=120.0)
    try:
        cache.request(50)
        assert cache.wait_for(50)
        assert not any(cache.has(i) for i in (49, 51, 52))  # the worker waits for shown()
        cache.shown(50)
        assert cache.wait_for(50 + cache.ahead) and cache.wait_for(50 - cache.behind)
    finally:
        cache.close()
    patient = FrameCache(Recording.open(numbered), budget_bytes=40 * 24 * 32 * 3, decoder="thread",
                         prefetch_after_shown=True, shown_wait_s=0.05)
    try:  # nobody says it is shown (a hidden tab): the prefetch goes on after the wait
        patient.request(50)
        assert patient.wait_for(50 + patient.ahead, timeout=30)
    finally:
        patient.close()


@pytest.mark.skipif(not hasattr(os, "getpriority"), reason="process priorities are a POSIX call")
def test_the_decoder_process_runs_below_the_gui(numbered):
    cache = FrameCache(Recording.open(numbered), budget_bytes=40 * 24 * 32 * 3)
    try:
        assert cache.wait_for_process(timeout=60), "the decoder process did not start"
        from usdemo.recording.decoder import DECODER_NICE

        child = cache._process._child.pid
        ours = os.getpriority(os.PRIO_PROCESS, 0)
        assert os.getpriority(os.PRIO_PROCESS, child) == min(ours + DECODER_NICE, 19)  # 19: the lowest there is
    finally:
        cache.close()


def test_plots_fit_y_to_the_samples_in_view_and_keep_it_while_the_cursor_moves(qtbot, numbered):
    from usdemo.gui.annotate.plots import SignalPlots

    plots = SignalPlots(window_s=1.0)
    qtbot.addWidget(plots)
    cache = FrameCache(Recording.open(numbered), decoder="thread")
    windows = []
    cache.on_window = windows.append
    plots.window_wanted.connect(cache.request_window)
    try:
        plots.reset(3.0, missing=[])
        qtbot.waitUntil(lambda: bool(windows))
        plots.set_window(windows[-1])
        # force in view (0-1 s): Fx = t, Fy = -t, Fz = 5 + t, so y spans -1 .. 6 N
        lo, hi = plots.force.getViewBox().viewRange()[1]
        assert lo == pytest.approx(-1.0, abs=0.2) and hi == pytest.approx(6.0, abs=0.2)
        for t in (0.2, 0.5, 0.9):  # moving the cursor on the page leaves y as it is
            plots.set_cursor(t)
            assert plots.force.getViewBox().viewRange()[1] == pytest.approx([lo, hi])
        plots.set_cursor(2.5)  # the next page: y follows what is in view there
        qtbot.waitUntil(lambda: len(windows) >= 2)
        plots.set_window(windows[-1])
        x0, x1 = plots.visible_range()
        lo, hi = plots.force.getViewBox().viewRange()[1]
        assert lo == pytest.approx(-min(x1, 3.0), abs=0.3) and hi == pytest.approx(5 + min(x1, 3.0), abs=0.3)
        pose_lo, pose_hi = plots.pose.getViewBox().viewRange()[1]
        assert pose_lo < -5 and pose_hi > 5  # roll swings +-10 degrees
    finally:
        cache.close()


def test_timeline_repaints_only_the_strips_under_the_old_and_new_cursor(qtbot):
    from PySide6.QtCore import QEvent, QObject
    from PySide6.QtWidgets import QApplication

    from usdemo.gui.annotate.timeline import LabelTimeline

    class Paints(QObject):
        def __init__(self):
            super().__init__()
            self.regions = []

        def eventFilter(self, obj, event):
            if event.type() == QEvent.Type.Paint:
                self.regions.append(event.region())
            return False

    timeline = LabelTimeline()
    qtbot.addWidget(timeline)
    timeline.resize(600, 40)
    timeline.set_lanes([("alice", np.full(100, ABSENT, dtype=np.int8), False)])
    timeline.set_cursor(10)
    paints = Paints()
    timeline.installEventFilter(paints)
    timeline.show()
    qtbot.waitUntil(lambda: bool(paints.regions))  # the first paint: all of it
    QApplication.processEvents()  # anything else the window had posted
    paints.regions.clear()
    timeline.set_cursor(70)
    qtbot.waitUntil(lambda: bool(paints.regions))
    region = paints.regions[0]
    old_x, new_x = (int(round(timeline._x_of(f + 0.5))) for f in (10, 70))
    y = timeline.height() // 2
    for x in (old_x - 1, old_x + 1, new_x - 1, new_x + 1):  # the 2 px lines, whole
        assert region.contains(QPoint(x, y))
    assert not region.contains(QPoint((old_x + new_x) // 2, y))  # not the lane between them
    assert sum(r.width() for r in region) <= 20
