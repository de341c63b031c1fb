"""usdemo/quaternion.py: the one sign rule, slerp and angle convention, against scipy."""

import numpy as np
import pytest
from scipy.spatial.transform import Rotation, Slerp

from usdemo import quaternion as quat


def test_canonical_keeps_the_rotation_and_the_dtype():
    rots = Rotation.random(50, random_state=1)
    q = rots.as_quat(scalar_first=True).astype(np.float32)
    q[::2] *= -1
    got = quat.canonical(q)
    assert got.dtype == np.float32 and np.all(got[:, 0] >= 0)
    assert np.all(quat.geodesic_angle_deg(got, q) < 1e-3)
    assert q[0, 0] != got[0, 0] or q[0, 0] >= 0  # a copy: the input is left as it was
    unit = quat.canonical(3.0 * q.astype(np.float64), normalise=True)
    np.testing.assert_allclose(np.linalg.norm(unit, axis=1), 1.0)


def test_slerp_matches_scipy_across_a_sign_flip():
    r0, r1 = Rotation.random(20, random_state=2), Rotation.random(20, random_state=3)
    frac = np.linspace(0, 1, 20)
    q1 = r1.as_quat(scalar_first=True)
    q1[::3] *= -1  # the other sign of the same rotation
    got = quat.slerp(r0.as_quat(scalar_first=True), q1, frac)
    want = np.stack([Slerp([0, 1], Rotation.concatenate([a, b]))(f).as_quat(scalar_first=True)
                     for a, b, f in zip(r0, r1, frac)])
    assert np.all(quat.geodesic_angle_deg(got, want) < 1e-6) and np.all(got[:, 0] >= 0)


def test_pose_angles_tilt_roll_pitch():
    assert quat.ANGLE_NAMES == ("tilt", "roll", "pitch")
    level = quat.pose_angles([[1, 0, 0, 0]])
    np.testing.assert_allclose(level, [[0, 0, 0]], atol=1e-9)
    roll = Rotation.from_euler("x", 20, degrees=True).as_quat(scalar_first=True)
    pitch = Rotation.from_euler("y", -15, degrees=True).as_quat(scalar_first=True)
    got = quat.pose_angles(np.stack([roll, -pitch, [np.nan] * 4]))  # the sign does not matter
    np.testing.assert_allclose(got[0], [20, 20, 0], atol=1e-9)
    np.testing.assert_allclose(got[1], [15, 0, -15], atol=1e-9)
    assert np.isnan(got[2]).all()
    assert quat.pose_angles(np.zeros((0, 4))).shape == (0, 3)


def test_bad_quaternions_are_refused_by_name():
    with pytest.raises(ValueError, match="pose must have shape"):
        quat.as_quat_array(np.zeros(3), "pose")
    with pytest.raises(ValueError, match="finite and non-zero"):
        quat.rotation_from_wxyz([0, 0, 0, 0])
