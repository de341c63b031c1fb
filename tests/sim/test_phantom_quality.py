"""Ground-truth quality q*: range, vectorisation, and that force decides the label."""

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from usdemo.sim import QUALITY_THRESHOLD, geodesic_angle_deg, make_subject, make_subjects
from usdemo.sim.quality import APERTURE_HALF_M, SENSOR_TO_TIP_M, label, quality, quality_terms


@pytest.fixture(scope="module")
def subject():
    return make_subject(2)


def _best(s):
    return np.asarray(s.best_quat_wxyz), np.asarray(s.best_offset_mm)


def _wrench(fz, fx=0.0, fy=0.0, contact_moment=0.0):
    return np.array([fx, fy, fz, -SENSOR_TO_TIP_M * fy, SENSOR_TO_TIP_M * fx + contact_moment, 0.0])


def _tilted(s, axis, deg):
    rot = s.best_rotation * Rotation.from_rotvec(np.radians(deg) * np.eye(3)[axis])
    q = np.roll(rot.as_quat(), 1)
    return q if q[0] >= 0 else -q


def test_best_view_in_the_window_is_near_perfect(subject):
    q, o = _best(subject)
    lo, hi = subject.force_window_n
    value = quality(subject, q, _wrench(0.5 * (lo + hi)), o)
    assert isinstance(value, float)
    assert value > 0.97
    assert label(subject, q, _wrench(0.5 * (lo + hi)), o) == 1


def test_vectorised_range_and_types(subject):
    rng = np.random.default_rng(0)
    n = 2000
    quats = Rotation.random(n, random_state=1).as_quat()[:, [3, 0, 1, 2]]
    wrench = np.column_stack([rng.normal(0, 2, (n, 2)), rng.uniform(-2, 25, n), rng.normal(0, 0.05, (n, 3))])
    offset = rng.normal(0, 5, (n, 2))
    values = quality(subject, quats, wrench, offset)
    assert values.shape == (n,) and values.dtype == np.float64
    assert np.all((values >= 0) & (values <= 1))
    labels = label(subject, quats, wrench, offset)
    assert labels.dtype == np.uint8 and set(np.unique(labels)) <= {0, 1}
    assert np.array_equal(labels, (values >= QUALITY_THRESHOLD).astype(np.uint8))
    # one pose broadcast against many wrenches
    q, o = _best(subject)
    assert quality(subject, q, wrench[:5], o).shape == (5,)


def test_q_and_minus_q_are_the_same_orientation(subject):
    q, o = _best(subject)
    w = _wrench(np.mean(subject.force_window_n))
    assert quality(subject, q, w, o) == pytest.approx(quality(subject, -q, w, o), abs=1e-12)
    assert geodesic_angle_deg(q, -q) == pytest.approx(0.0, abs=1e-6)


def test_force_matters_same_pose_bad_outside_the_window():
    for s in make_subjects(5):
        q, o = _best(s)
        lo, hi = s.force_window_n
        assert label(s, q, _wrench(0.5 * (lo + hi)), o) == 1
        assert label(s, q, _wrench(lo - 1.0), o) == 0  # too soft
        assert label(s, q, _wrench(hi + 1.0), o) == 0  # too hard
        assert label(s, q, _wrench(0.5 * (lo + hi), fx=s.max_shear_n + 1.0), o) == 0  # pushed sideways
        lift = 0.5 * (lo + hi) * APERTURE_HALF_M / 3.0  # the moment that unloads one end of the face
        assert label(s, q, _wrench(0.5 * (lo + hi), contact_moment=lift), o) == 0  # face rocked
        assert label(s, q, _wrench(lo + 0.8), o) == 1 and label(s, q, _wrench(hi - 0.8), o) == 1


def test_window_edges_are_sharp(subject):
    q, o = _best(subject)
    lo = subject.force_window_n[0]
    fz = np.linspace(lo - 1.5, lo + 1.5, 61)
    wrenches = np.array([_wrench(f) for f in fz])
    values = quality(subject, q, wrenches, o)
    assert np.all(np.diff(values) >= -1e-12)  # monotone rise through the low edge
    assert values[0] < 0.05 and values[-1] > 0.95


def test_tolerance_is_anisotropic_and_pose_degrades_smoothly(subject):
    _, o = _best(subject)
    w = _wrench(np.mean(subject.force_window_n))
    out_of_plane = [quality(subject, _tilted(subject, 0, d), w, o) for d in (0, 3, 6, 12, 24)]
    in_plane = [quality(subject, _tilted(subject, 1, d), w, o) for d in (0, 3, 6, 12, 24)]
    assert np.all(np.diff(out_of_plane) < 0) and np.all(np.diff(in_plane) < 0)
    assert in_plane[3] > out_of_plane[3]  # rocking in the image plane is tolerated more
    assert out_of_plane[-1] < 0.01


def test_offset_from_the_ideal_spot_lowers_quality(subject):
    q, o = _best(subject)
    w = _wrench(np.mean(subject.force_window_n))
    values = [quality(subject, q, w, o + [d, 0.0]) for d in (0.0, 2.0, 5.0, 10.0)]
    assert np.all(np.diff(values) < 0)
    assert label(subject, q, w, o + [12.0, 0.0]) == 0


def test_terms_multiply_to_the_total(subject):
    q, o = _best(subject)
    t = quality_terms(subject, q, _wrench(subject.force_window_n[0] - 0.3), o)
    assert t.total[0] == pytest.approx(t.view[0] * t.window[0] * t.contact[0] * t.shear[0])
    assert t.window[0] < 0.5 < t.view[0]


@pytest.mark.parametrize("args", [
    (np.zeros(3), np.zeros(6), np.zeros(2)),
    (np.array([1.0, 0, 0, 0]), np.zeros(5), np.zeros(2)),
    (np.array([1.0, 0, 0, 0]), np.full(6, np.nan), np.zeros(2)),
])
def test_malformed_inputs_raise_value_error(subject, args):
    with pytest.raises(ValueError, match=r"^(quat_wxyz|wrench) must"):
        quality(subject, *args)
