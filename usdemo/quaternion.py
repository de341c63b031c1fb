"""Probe orientation, one way everywhere: scalar-first ``wxyz`` quaternions on scipy's Rotation.

- **Sign**: q and -q are one rotation and IMUs send both; :func:`canonical` picks w >= 0.
- **Slerp**: :func:`slerp` between bracketing samples, the short way round whatever the
  signs (the closed form, checked against ``scipy.spatial.transform.Slerp`` in the tests).
- **Angles on screen**: :func:`pose_angles` is the one convention every view shows,
  named :data:`ANGLE_NAMES` on the plots: *tilt* of the probe axis from the IMU
  reference's vertical, then *roll* (about x) and *pitch* (about y) of a z-y-x Euler
  decomposition. Yaw is left out because a 6-axis IMU's heading has no fixed reference.
  A sonographer reads the same three numbers live in Acquire and later in Annotate.
"""

from __future__ import annotations

import numpy as np
from scipy.spatial.transform import Rotation

ANGLE_NAMES = ("tilt", "roll", "pitch")
ANGLE_AXIS_LABEL = "tilt / roll / pitch (°)"


def as_quat_array(quat_wxyz, name: str = "quat_wxyz") -> np.ndarray:
    """(4,) or (N, 4) float64 unit quaternions; ValueError on wrong shape, NaN or zero norm."""
    q = np.asarray(quat_wxyz, dtype=np.float64)
    if q.shape[-1:] != (4,) or q.ndim not in (1, 2):
        raise ValueError(f"{name} must have shape (4,) or (N, 4), got {q.shape}")
    norm = np.linalg.norm(q, axis=-1, keepdims=True)
    if not np.all(np.isfinite(norm)) or np.any(norm < 1e-9):
        raise ValueError(f"{name} must be finite and non-zero")
    return q / norm


def rotation_from_wxyz(quat_wxyz) -> Rotation:
    return Rotation.from_quat(as_quat_array(quat_wxyz), scalar_first=True)


def wxyz_from_rotation(rotation: Rotation) -> np.ndarray:
    """Scalar-first quaternion(s), canonicalised to ``w >= 0``."""
    return canonical(rotation.as_quat(scalar_first=True))


def canonical(quat_wxyz, normalise: bool = False) -> np.ndarray:
    """A copy with the sign that makes w >= 0 (float dtypes are kept, others become float64);
    ``normalise`` also scales each quaternion to unit length."""
    q = np.asarray(quat_wxyz)
    q = np.array(q, dtype=q.dtype if np.issubdtype(q.dtype, np.floating) else np.float64, copy=True)
    if normalise:
        q /= np.linalg.norm(q, axis=-1, keepdims=True)
    q[q[..., 0] < 0] *= -1.0
    return q


def slerp(q0_wxyz: np.ndarray, q1_wxyz: np.ndarray, frac: np.ndarray) -> np.ndarray:
    """(N, 4) rotations a fraction ``frac`` (N,) of the way from q0 to q1, the short way; w >= 0.

    Vectorised closed form: scipy's ``Slerp`` goes through two rotation compositions per
    query, several times slower for an hour of frames on a 2-core machine.
    """
    q0 = np.array(q0_wxyz, dtype=np.float64)
    q1 = np.array(q1_wxyz, dtype=np.float64)
    q0 /= np.linalg.norm(q0, axis=1, keepdims=True)
    q1 /= np.linalg.norm(q1, axis=1, keepdims=True)
    # Turn q1 to q0's side: a sample followed by the other sign of nearly the same
    # rotation must interpolate across a small angle, not through a half-turn.
    q1 *= np.where(np.einsum("ij,ij->i", q0, q1) < 0, -1.0, 1.0)[:, None]
    # Angle between the two 4-vectors, stable near 0 (arccos of the dot product is not).
    theta = 2.0 * np.arctan2(np.linalg.norm(q1 - q0, axis=1), np.linalg.norm(q1 + q0, axis=1))
    f = np.asarray(frac, dtype=np.float64)
    # sin(a theta) / sin(theta) written with sinc, exact at theta = 0; theta is at most
    # pi/2 here, so the denominator stays above 0.63.
    denominator = np.sinc(theta / np.pi)
    w0 = (1.0 - f) * np.sinc((1.0 - f) * theta / np.pi) / denominator
    w1 = f * np.sinc(f * theta / np.pi) / denominator
    return canonical(w0[:, None] * q0 + w1[:, None] * q1, normalise=True)


def geodesic_angle_deg(q1_wxyz, q2_wxyz) -> np.ndarray | float:
    """Rotation angle between two orientations, 2*acos(|<q1, q2>|), in degrees."""
    a = as_quat_array(q1_wxyz, "q1_wxyz")
    b = as_quat_array(q2_wxyz, "q2_wxyz")
    dot = np.clip(np.abs(np.sum(a * b, axis=-1)), 0.0, 1.0)
    angle = np.degrees(2.0 * np.arccos(dot))
    return float(angle) if np.ndim(angle) == 0 else angle


def pose_angles(quat_wxyz) -> np.ndarray:
    """(N, 3) degrees in :data:`ANGLE_NAMES` order: tilt, roll, pitch (NaN where a
    quaternion is not finite or near zero)."""
    q = np.asarray(quat_wxyz, dtype=np.float64).reshape(-1, 4)
    if len(q) == 0:
        return np.zeros((0, 3))
    norm = np.linalg.norm(q, axis=1)
    good = np.isfinite(norm) & (norm > 1e-6)
    out = np.full((len(q), 3), np.nan)
    if good.any():
        rot = Rotation.from_quat(q[good], scalar_first=True)
        axis = rot.apply([0.0, 0.0, 1.0])
        out[good, 0] = np.degrees(np.arccos(np.clip(axis[:, 2], -1.0, 1.0)))
        euler = rot.as_euler("ZYX", degrees=True)
        out[good, 1] = euler[:, 2]
        out[good, 2] = euler[:, 1]
    return out
