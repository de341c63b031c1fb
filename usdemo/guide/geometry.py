"""Probe states, the bound around the current one, and the rotation maths (scipy Rotation).

Conventions every part of guidance keeps:

- an orientation is a unit quaternion ``(w, x, y, z)`` with one sign, ``w >= 0``
  (q and -q are one rotation);
- a candidate orientation is the current one composed with a rotation vector in the
  probe frame, ``R' = R_t * exp(v)``, so its geodesic distance to ``R_t`` is ``|v|``;
- a wrench is the whole 6-d vector ``(Fx, Fy, Fz [N], Tx, Ty, Tz [N*m])`` in the probe
  frame, +Fz pressing; the bound limits the force change and the torque change, and
  every candidate presses with at least ``fz_min``.
"""

from __future__ import annotations

import dataclasses

import numpy as np
from scipy.spatial.transform import Rotation

from usdemo.errors import ConfigError

DEFAULT_BOUND_DEG = 10.0
DEFAULT_BOUND_FORCE_N = 3.0
DEFAULT_LEVER_M = 0.06  # torque bound = force bound * lever: a force change applied 6 cm from the sensor
DEFAULT_FZ_MIN_N = 1.0


def canonical(quat_wxyz) -> np.ndarray:
    """(4,) or (K, 4) float64 unit quaternions with w >= 0."""
    q = np.array(quat_wxyz, dtype=np.float64, copy=True)
    if q.shape[-1:] != (4,) or q.ndim not in (1, 2) or not np.all(np.isfinite(q)):
        raise ConfigError(f"an orientation must be 4 finite numbers (w, x, y, z), got shape {q.shape}")
    norm = np.linalg.norm(q, axis=-1, keepdims=True)
    if np.any(norm < 1e-9):
        raise ConfigError("an orientation quaternion has zero length")
    q = q / norm
    q[q[..., 0] < 0] *= -1.0
    return q


def rotation(quat_wxyz) -> Rotation:
    return Rotation.from_quat(canonical(quat_wxyz), scalar_first=True)


def quat_of(rot: Rotation) -> np.ndarray:
    return canonical(rot.as_quat(scalar_first=True))


def geodesic_deg(q1_wxyz, q2_wxyz) -> np.ndarray | float:
    """Rotation angle between orientations, 2*acos(|<q1, q2>|), degrees."""
    a, b = canonical(q1_wxyz), canonical(q2_wxyz)
    dot = np.clip(np.abs(np.sum(a * b, axis=-1)), 0.0, 1.0)
    angle = np.degrees(2.0 * np.arccos(dot))
    return float(angle) if np.ndim(angle) == 0 else angle


def compose(quat_wxyz, rotvec: np.ndarray) -> np.ndarray:
    """Candidates ``R_t * exp(v)`` for rotation vectors v (K, 3) in radians: (K, 4)."""
    return quat_of(rotation(quat_wxyz) * Rotation.from_rotvec(np.asarray(rotvec, dtype=np.float64)))


def offset_rotvec(quat_wxyz, candidates_wxyz) -> np.ndarray:
    """The probe-frame rotation vectors v with candidate = current * exp(v): (K, 3)."""
    return (rotation(quat_wxyz).inv() * rotation(candidates_wxyz)).as_rotvec()


def clip_norm(v: np.ndarray, limit: float) -> np.ndarray:
    """Scale rows of v whose norm exceeds ``limit`` back onto the sphere of that radius."""
    norm = np.linalg.norm(v, axis=-1, keepdims=True)
    scale = np.minimum(1.0, limit / np.maximum(norm, 1e-12))
    return v * scale


def uniform_ball(rng: np.random.Generator, n: int, dim: int, radius: float) -> np.ndarray:
    """n points uniform in the dim-ball of ``radius``."""
    direction = rng.standard_normal((n, dim))
    direction /= np.maximum(np.linalg.norm(direction, axis=1, keepdims=True), 1e-12)
    return direction * radius * rng.random((n, 1)) ** (1.0 / dim)


@dataclasses.dataclass(frozen=True)
class ProbeState:
    """What the rig measures of the probe: orientation (wxyz, w >= 0) and wrench."""

    quat_wxyz: np.ndarray
    wrench: np.ndarray

    @classmethod
    def of(cls, quat_wxyz, wrench) -> ProbeState:
        w = np.asarray(wrench, dtype=np.float64).reshape(-1)
        if w.shape != (6,) or not np.all(np.isfinite(w)):
            raise ConfigError(f"a wrench must be 6 finite numbers (Fx, Fy, Fz, Tx, Ty, Tz), got shape {np.shape(wrench)}")
        return cls(canonical(np.asarray(quat_wxyz, dtype=np.float64).reshape(-1)), w)


@dataclasses.dataclass(frozen=True)
class Bound:
    """How far one proposal may go from the current state.

    ``deg``: geodesic angle; ``force_n``: norm of the force change (Fx, Fy, Fz);
    torque change norm at most ``force_n * lever_m``; Fz at least ``fz_min``. When the
    probe presses less than ``fz_min`` now, candidates are raised to it even where that
    means a larger force change than ``force_n``.
    """

    deg: float = DEFAULT_BOUND_DEG
    force_n: float = DEFAULT_BOUND_FORCE_N
    fz_min: float = DEFAULT_FZ_MIN_N
    lever_m: float = DEFAULT_LEVER_M

    def __post_init__(self):
        if not (0.0 < self.deg <= 180.0):
            raise ConfigError(f"the angle bound must be in (0, 180] degrees, got {self.deg}")
        if not self.force_n > 0.0:
            raise ConfigError(f"the force bound must be > 0 N, got {self.force_n}")
        if not self.fz_min >= 0.0:
            raise ConfigError(f"the minimum contact force must be >= 0 N, got {self.fz_min}")
        if not self.lever_m > 0.0:
            raise ConfigError(f"the lever must be > 0 m, got {self.lever_m}")

    @property
    def rad(self) -> float:
        return float(np.radians(self.deg))

    @property
    def torque_nm(self) -> float:
        return self.force_n * self.lever_m

    def clip(self, current: ProbeState, rotvec: np.ndarray, dwrench: np.ndarray):
        """Offsets pulled into the bound: (rotation vectors (K, 3), wrenches (K, 6)), Fz >= fz_min."""
        rotvec = clip_norm(np.asarray(rotvec, dtype=np.float64), self.rad)
        dwrench = np.asarray(dwrench, dtype=np.float64)
        dwrench = np.concatenate([clip_norm(dwrench[:, :3], self.force_n), clip_norm(dwrench[:, 3:], self.torque_nm)], 1)
        wrench = current.wrench[None, :] + dwrench
        wrench[:, 2] = np.maximum(wrench[:, 2], self.fz_min)
        return rotvec, wrench

    def project(self, current: ProbeState, rotvec: np.ndarray, dwrench: np.ndarray):
        """Offsets pulled into the bound: (candidate quats (K, 4), wrenches (K, 6))."""
        rotvec, wrench = self.clip(current, rotvec, dwrench)
        return compose(current.quat_wxyz, rotvec), wrench

    def wrench_ok(self, current: ProbeState, wrenches: np.ndarray, tol: float = 1e-6) -> np.ndarray:
        """Which wrenches (K,) are within the force and torque bounds and press >= fz_min."""
        wrenches = np.atleast_2d(np.asarray(wrenches, dtype=np.float64))
        d = wrenches - current.wrench[None, :]
        ok = wrenches[:, 2] >= self.fz_min - tol
        force_ok = np.einsum("ij,ij->i", d[:, :3], d[:, :3]) <= (self.force_n + tol) ** 2
        if current.wrench[2] < self.fz_min:  # raised to the minimum contact force: judge the rest of the change
            d_raise = d[:, :3].copy()
            d_raise[:, 2] = np.where(wrenches[:, 2] <= self.fz_min + tol, 0.0, wrenches[:, 2] - self.fz_min)
            force_ok |= np.einsum("ij,ij->i", d_raise, d_raise) <= (self.force_n + tol) ** 2
        ok &= force_ok
        ok &= np.einsum("ij,ij->i", d[:, 3:], d[:, 3:]) <= (self.torque_nm + tol) ** 2
        return ok

    def angle_ok(self, current: ProbeState, quats: np.ndarray) -> np.ndarray:
        """Which orientations (K,) lie within ``deg`` of the current one: |<q, q_t>| >= cos(deg / 2)."""
        quats = np.atleast_2d(np.asarray(quats, dtype=np.float64))
        dot = np.abs(quats @ current.quat_wxyz) / np.linalg.norm(quats, axis=1)
        return dot >= np.cos(np.radians(self.deg + 1e-4) / 2.0)

    def contains(self, current: ProbeState, quats: np.ndarray, wrenches: np.ndarray, tol: float = 1e-6) -> np.ndarray:
        """Which candidates (K,) lie within the bound of ``current`` (and press >= fz_min)."""
        return self.angle_ok(current, quats) & self.wrench_ok(current, wrenches, tol)

    def to_dict(self) -> dict:
        return dataclasses.asdict(self)
