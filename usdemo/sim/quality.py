"""Ground-truth image quality q*(pose, force, offset) of the phantom, and its label.

q* = q_view * q_window * q_contact * q_shear, each factor in [0, 1]; a frame is good
when q* >= QUALITY_THRESHOLD (docs/phantom.md, "Ground truth").

- q_view: orientation and probe position against the subject's best view (the image shows it);
- q_window: the compression ratio indentation / (fat + muscle) inside the subject's
  compression window: too little leaves the kidney behind uncompressed fat and bowel
  gas, too much distorts it and hurts. The force that gives it depends on the layers'
  thickness and stiffness, which the image shows, so image and force decide together;
- q_contact: both ends of the face coupled (absolute gel-film pressure; a lifted end
  shadows its side of the image, so the image shows it);
- q_shear: the lateral force within static friction (mu * Fz); beyond it the probe
  slips and the skin is dragged, which no single frame shows but the sensor measures.
"""

from __future__ import annotations

import dataclasses

import numpy as np

from usdemo.sim.frames import rotation_from_wxyz
from usdemo.sim.subject import Subject, compression_ratio

QUALITY_THRESHOLD = 0.5
COMPRESSION_EDGE = 0.006  # width of the logistic edges of the compression window (ratio units)
CONTACT_EDGE_N = 0.4
SHEAR_EDGE_N = 0.3
COUPLING_N = 1.0  # equivalent edge pressure (N) below which the gel film at that end breaks
SENSOR_TO_TIP_M = 0.06  # F/T sensor origin to the probe face, along the beam
APERTURE_HALF_M = 0.026  # half the length of the convex array along the image's lateral axis


def _logistic(x: np.ndarray) -> np.ndarray:
    return 0.5 * (1.0 + np.tanh(0.5 * x))


def contact_moment(wrench: np.ndarray) -> np.ndarray:
    """Moment about the probe's elevational axis that the face itself transmits (N*m).

    The sensor sits SENSOR_TO_TIP_M behind the face, so a lateral force Fx at the face
    reads as torque L*Fx about y; what is left over comes from uneven face pressure.
    """
    return wrench[..., 4] - SENSOR_TO_TIP_M * wrench[..., 0]


def edge_force(wrench: np.ndarray, u: np.ndarray | float) -> np.ndarray:
    """Face pressure as an equivalent normal force at lateral position u in [-1, 1].

    A linear pressure profile over a face of half length a carrying Fz and moment M
    gives Fz - 3*M*u/a; a negative value means that part of the face lifts off.
    """
    return wrench[..., 2] - 3.0 * contact_moment(wrench) * u / APERTURE_HALF_M


@dataclasses.dataclass
class QualityTerms:
    view: np.ndarray  # orientation and offset alignment
    window: np.ndarray  # compression ratio inside the subject's window
    contact: np.ndarray  # both ends of the face in contact
    shear: np.ndarray  # lateral force within static friction
    total: np.ndarray
    compression: np.ndarray | None = None  # indentation / (fat + muscle)

    @property
    def image(self) -> np.ndarray:
        """The part of q* a single image shows: the view and the coupling."""
        return self.view * self.contact

    @property
    def force_only_bad(self) -> np.ndarray:
        """Frames that look acceptable (image part >= threshold) but are not: only force tells."""
        return (self.image >= QUALITY_THRESHOLD) & (self.total < QUALITY_THRESHOLD)


def _broadcast_inputs(quat_wxyz, wrench, offset_mm):
    q = np.asarray(quat_wxyz, dtype=np.float64)
    w = np.asarray(wrench, dtype=np.float64)
    o = np.asarray(offset_mm, dtype=np.float64)
    for arr, n, name in ((q, 4, "quat_wxyz"), (w, 6, "wrench"), (o, 2, "offset_mm")):
        if arr.ndim not in (1, 2) or arr.shape[-1] != n:
            raise ValueError(f"{name} must have shape ({n},) or (N, {n}), got {arr.shape}")
        if not np.all(np.isfinite(arr)):
            raise ValueError(f"{name} must be finite")
    scalar = q.ndim == w.ndim == o.ndim == 1
    lead = np.broadcast_shapes(q.shape[:-1], w.shape[:-1], o.shape[:-1])
    q = np.broadcast_to(q, lead + (4,)).reshape(-1, 4)
    w = np.broadcast_to(w, lead + (6,)).reshape(-1, 6)
    o = np.broadcast_to(o, lead + (2,)).reshape(-1, 2)
    return q, w, o, scalar


def quality_terms(subject: Subject, quat_wxyz, wrench, offset_mm=(0.0, 0.0)) -> QualityTerms:
    """Every factor of q*, each of shape (N,) (N = 1 for single inputs)."""
    q, w, o, _ = _broadcast_inputs(quat_wxyz, wrench, offset_mm)
    rel = (subject.best_rotation.inv() * rotation_from_wxyz(q)).as_rotvec()
    tol = np.radians(subject.tolerance_deg)
    m2 = np.sum((rel / tol) ** 2, axis=1)
    m2 += np.sum((o - np.asarray(subject.best_offset_mm)) ** 2, axis=1) / subject.offset_tolerance_mm**2
    view = np.exp(-0.5 * m2)

    lo, hi = subject.compression_window
    fz = w[:, 2]
    c = np.atleast_1d(compression_ratio(subject, fz))
    window = _logistic((c - lo) / COMPRESSION_EDGE) * _logistic((hi - c) / COMPRESSION_EDGE)
    weakest_edge = fz - 3.0 * np.abs(contact_moment(w)) / APERTURE_HALF_M
    contact = _logistic((weakest_edge - COUPLING_N) / CONTACT_EDGE_N)
    grip = subject.friction * np.maximum(fz, 0.0)
    shear = _logistic((grip - np.hypot(w[:, 0], w[:, 1])) / SHEAR_EDGE_N)
    return QualityTerms(view, window, contact, shear, view * window * contact * shear, c)


def quality(subject: Subject, quat_wxyz, wrench, offset_mm=(0.0, 0.0)) -> np.ndarray | float:
    """q* in [0, 1]: a float for single inputs, (N,) when any input is (N, k)."""
    _, _, _, scalar = _broadcast_inputs(quat_wxyz, wrench, offset_mm)
    total = quality_terms(subject, quat_wxyz, wrench, offset_mm).total
    return float(total[0]) if scalar else total


def label(subject: Subject, quat_wxyz, wrench, offset_mm=(0.0, 0.0)) -> np.ndarray | int:
    """1 (good) where q* >= QUALITY_THRESHOLD, else 0."""
    q = quality(subject, quat_wxyz, wrench, offset_mm)
    if isinstance(q, float):
        return int(q >= QUALITY_THRESHOLD)
    return (q >= QUALITY_THRESHOLD).astype(np.uint8)
