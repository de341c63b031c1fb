"""The frame cache with frames read as raw chunks and decompressed in parallel threads."""

from __future__ import annotations

import threading

import numpy as np
import pytest

from usdemo.recording.frame_cache import FrameCache
from usdemo.recording import Recording, RecordingWriter

SHAPE = (24, 32)
N_FRAMES = 90


def frame_pattern(i: int) -> np.ndarray:
    """Frame i is recognisable from any pixel: (i, 2i, 255 - i) mod 256."""
    return np.broadcast_to(np.array([i % 256, (2 * i) % 256, (255 - i) % 256], dtype=np.uint8), SHAPE + (3,)).copy()


@pytest.fixture(scope="module", params=["lz4", "zstd-1"])
def numbered(request, tmp_path_factory):
    """Frames that say their index; lz4 (decoded here) and zstd (no codec here: h5py decodes)."""
    path = tmp_path_factory.mktemp("chunks") / f"numbered-{request.param}.h5"
    with RecordingWriter(path, subject="S1", frame_shape=SHAPE, compression=request.param, min_free_bytes=0) as w:
        w.append("video", np.stack([frame_pattern(i) for i in range(N_FRAMES)]), (np.arange(N_FRAMES) * 1e9 / 30).astype(np.int64))
        t_ft = np.arange(3000) / 1000.0
        w.append("ft", np.c_[t_ft, -t_ft, 5 + t_ft, 0 * t_ft, 0 * t_ft, 0 * t_ft].astype(np.float32), (t_ft * 1e9).astype(np.int64))
    return path


def test_chunk_decoder_prefetches_ahead_in_the_direction_of_travel(numbered):
    cache = FrameCache(Recording.open(numbered), budget_bytes=30 * 24 * 32 * 3, decoder="chunks")
    try:
        assert cache.decoder == "chunks"
        cache.request(40, direction=1)
        assert cache.wait_for(40 + cache.ahead, timeout=30) and cache.wait_for(40 - cache.behind, timeout=30)
        assert all(cache.has(i) for i in range(40 - cache.behind, 40 + cache.ahead + 1))
        for i in (40, 45, 40 + cache.ahead):
            frame = cache.get(i)
            assert np.array_equal(frame, frame_pattern(i)) and not frame.flags.writeable
        cache.request(60, direction=-1)  # turning round: ahead now means lower indices
        assert cache.wait_for(60 - cache.ahead, timeout=30)
        assert sum(cache.has(i) for i in range(N_FRAMES)) <= cache.capacity
    finally:
        cache.close()


def test_chunk_decoder_keeps_the_frame_on_screen_and_reads_windows(numbered):
    windows, got_window = [], threading.Event()
    cache = FrameCache(Recording.open(numbered), budget_bytes=10 * 24 * 32 * 3, decoder="chunks",
                       on_window=lambda w: (windows.append(w), got_window.set()))
    try:
        cache.request(0)
        assert cache.wait_for(0, timeout=30)
        shown = cache.get(0)
        for start in (30, 60, 80):
            cache.request(start)
            assert cache.wait_for(start, timeout=30)
        assert cache.has(0) and np.array_equal(shown, frame_pattern(0))
        cache.request_window(1.0, 2.0)
        assert got_window.wait(30)  # read by the worker, which the request woke
    finally:
        cache.close()
    assert windows and 0.99 <= windows[0].streams["ft"][0][0] <= 1.0
    assert np.array_equal(shown, frame_pattern(0))  # still valid after the cache is gone


@pytest.mark.parametrize("decoder", ["process", "h5py-process"])
def test_helper_process_decodes_batches_into_shared_slots(numbered, decoder):
    cache = FrameCache(Recording.open(numbered), budget_bytes=40 * 24 * 32 * 4, decoder=decoder)
    try:
        assert cache.wait_for_process(timeout=60), "the decoder process did not start"
        cache.request(10)
        assert cache.wait_for(10 + cache.ahead, timeout=30) and cache.wait_for(10 - cache.behind, timeout=30)
        assert cache.stats.decoded_in_process > 0
        for i in (10, 11, 10 + cache.ahead):
            assert np.array_equal(cache.get(i), frame_pattern(i))  # RGB, whatever the slots hold
        shown = cache.get_for_display(12)
        assert shown.shape == SHAPE + ((4,) if decoder == "process" else (3,))
        if decoder == "process":  # B, G, R, 255: Qt's RGB32
            assert np.array_equal(shown[..., :3], frame_pattern(12)[..., ::-1]) and (shown[..., 3] == 255).all()
    finally:
        cache.close()
