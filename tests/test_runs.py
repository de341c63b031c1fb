"""usdemo/runs.py: the one finder of runs of frames."""

import numpy as np
import pytest

from usdemo.runs import find_runs


def test_runs_of_equal_values():
    assert find_runs(np.array([1, 1, 0, 0, 0, -1, 1])) == [(0, 2), (2, 5), (5, 6), (6, 7)]
    assert find_runs(np.array([], dtype=np.int8)) == []
    assert find_runs(np.array([3])) == [(0, 1)]


def test_keys_and_frame_jumps():
    keys = [("s1", "a"), ("s1", "a"), ("s1", "a"), ("s1", "b"), ("s2", "b")]
    frames = [10, 11, 13, 14, 15]  # 11 -> 13 jumps: a new run although the key is the same
    assert find_runs(keys, frames) == [(0, 2), (2, 3), (3, 4), (4, 5)]
    with pytest.raises(ValueError, match="frame numbers"):
        find_runs([1, 2], [1])
