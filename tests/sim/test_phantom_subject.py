"""Subjects: deterministic, distinct, and their best view really looks at the kidney."""

import dataclasses
import pickle

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from usdemo.errors import ConfigError
from usdemo.sim import make_subject, make_subjects


def test_same_arguments_give_the_same_subject():
    assert make_subject(3, seed=7) == make_subject(3, seed=7)
    assert make_subjects(4, seed=1) == [make_subject(i, 1) for i in range(1, 5)]


def test_subjects_differ_in_anatomy_view_and_force_window():
    subjects = make_subjects(5)
    assert [s.pseudonym for s in subjects] == [f"SIM-0{i}" for i in range(1, 6)]
    for field in ("target_depth_mm", "target_angle_deg", "best_quat_wxyz", "force_window_n"):
        values = [getattr(s, field) for s in subjects]
        assert len(set(values)) == 5, field
    assert make_subject(1, seed=0) != make_subject(1, seed=1)


def test_values_stay_in_plausible_ranges():
    for s in make_subjects(8, seed=3):
        lo, hi = s.force_window_n
        assert 1.5 <= lo < hi <= 30.0
        c_lo, c_hi = s.compression_window
        assert 0.07 < c_lo < c_hi < 0.32
        assert s.target_depth_mm > s.skin_mm + s.soft_layers_mm + 30.0
        q = np.asarray(s.best_quat_wxyz)
        assert q[0] > 0 and abs(np.linalg.norm(q) - 1) < 1e-12
        tilt = np.degrees(np.arccos(s.best_rotation.apply([0, 0, 1])[2]))
        assert 5.0 < tilt < 20.0  # the best view is not the vertical start


def test_best_view_beam_aims_at_the_kidney_and_holds_its_long_axis():
    for s in make_subjects(5):
        r = s.best_rotation.as_matrix()
        window = np.array([*s.best_offset_mm, 0.0])
        to_centre = s.kidney_center_mm - window
        to_centre /= np.linalg.norm(to_centre)
        assert np.allclose(r[:, 2], to_centre, atol=1e-9)
        long_axis = s.kidney_axes[:, 0]
        assert abs(long_axis @ r[:, 1]) < 1e-9  # the long axis lies in the image plane
        assert np.allclose(s.kidney_axes.T @ s.kidney_axes, np.eye(3), atol=1e-12)
        assert np.linalg.det(r) == pytest.approx(1.0)


def test_subject_is_frozen_and_picklable():
    s = make_subject(2)
    with pytest.raises(dataclasses.FrozenInstanceError, match="cannot assign to field"):
        s.index = 5
    assert pickle.loads(pickle.dumps(s)) == s
    assert isinstance(s.best_rotation, Rotation)


@pytest.mark.parametrize("bad", [0, -1, 1.5, "1", True])
def test_bad_subject_index_is_a_config_error(bad):
    with pytest.raises(ConfigError, match="subject index"):
        make_subject(bad)


def test_bad_subject_count_is_a_config_error():
    with pytest.raises(ConfigError, match="number of subjects"):
        make_subjects(0)


def test_24_habitus_presets_then_a_seeded_generator():
    from usdemo.sim.subject import SUBJECT_PRESETS

    assert len(SUBJECT_PRESETS) >= 24
    subjects = make_subjects(30)
    assert {s.habitus for s in subjects[:24]} >= {"lean", "average", "overweight", "obese", "athletic", "elderly"}
    layers = [s.soft_layers_mm for s in subjects[:24]]
    assert max(layers) > 1.8 * min(layers)  # habitus varies, and so does the force the window needs
    assert make_subject(27, seed=4) == make_subject(27, seed=4) != make_subject(27, seed=5)


def test_the_force_window_follows_from_the_layers():
    from usdemo.sim.subject import compression_ratio, force_for_compression

    for s in make_subjects(24):
        lo, hi = s.force_window_n
        assert compression_ratio(s, lo) == pytest.approx(s.compression_window[0], rel=1e-6)
        assert compression_ratio(s, hi) == pytest.approx(s.compression_window[1], rel=1e-6)
        assert force_for_compression(s, compression_ratio(s, 7.0)) == pytest.approx(7.0, rel=1e-6)
