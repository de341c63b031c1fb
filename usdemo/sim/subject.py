"""Simulated subjects: anatomy, habitus, best view and acceptable contact of each volunteer.

Subject frame (millimetres): origin at the acoustic window on the skin where the
sonographer first puts the probe, +z pointing into the patient, x and y on the skin.
The kidney centre lies deep below and a little to the side of the window, so the best
view needs the probe tilted by 7-16 degrees and turned about its axis to lie along the
kidney's long axis. See docs/phantom.md for every parameter.

The acceptable contact is not drawn per subject: it follows from the body. The probe
must compress the soft layers above the kidney (fat and muscle, which the image shows)
by a ratio in COMPRESSION_WINDOW (times a small personal residual); the force that
takes depends on how thick and how stiff those layers are (:func:`force_for_compression`).
SUBJECT_PRESETS holds 24 habitus presets; indices beyond them are drawn by a seeded
generator from the same population.
"""

from __future__ import annotations

import dataclasses
import functools

import numpy as np
from scipy.spatial.transform import Rotation

from usdemo.errors import ConfigError
from usdemo.sim.frames import wxyz_from_rotation


@dataclasses.dataclass(frozen=True)
class Subject:
    index: int  # 1-based
    pseudonym: str  # "SIM-01" ...
    target_depth_mm: float  # vertical depth of the kidney centre below the window
    target_lateral_mm: tuple[float, float]  # (x, y) of the kidney centre on the skin plane
    target_axes_mm: tuple[float, float, float]  # semi-axes: long, width, thickness
    target_angle_deg: float  # long axis direction on the skin plane, from +x towards +y
    target_incline_deg: float  # long axis inclination below the skin plane
    target_roll_deg: float  # rotation of the kidney about its long axis
    sinus_fraction: tuple[float, float]  # renal sinus semi-axes, fractions (long, across)
    cortex_inner: float  # normalised radius where cortex gives way to medulla
    medulla_inner: float  # normalised radius where medulla gives way to sinus fat
    n_pyramids: int
    skin_mm: float
    fat_mm: float
    muscle_mm: float
    fat_echo: float  # mean echogenicity relative to deep parenchyma (1.0)
    cortex_echo: float
    stiffness_n_per_mm: float  # initial slope of force vs indentation of the soft layers
    rib_depth_mm: float  # depth of the two rib centres
    rib_gap_mm: float  # half the distance between the ribs bounding the window
    rib_angle_deg: float  # rib direction relative to the best view's lateral axis
    breathing_mm: float  # kidney excursion along its long axis, peak
    breathing_period_s: float
    breathing_phase: float  # radians at t = 0
    best_offset_mm: tuple[float, float]  # ideal probe position on the skin
    best_quat_wxyz: tuple[float, float, float, float]
    tolerance_deg: tuple[float, float, float]  # out of plane, in plane, about the beam
    offset_tolerance_mm: float
    force_window_n: tuple[float, float]  # Fz that gives the compression window (derived, in N)
    max_shear_n: float  # static friction times the window's middle force (derived, in N)
    habitus: str = "average"
    fibrosity: float = 0.5  # share of fibrous septa in the fat: raises its echo and its stiffness
    compression_window: tuple[float, float] = (0.10, 0.24)  # acceptable indentation / (fat + muscle)
    friction: float = 0.35  # static gel-on-skin friction coefficient

    @property
    def soft_layers_mm(self) -> float:
        """Thickness of the compressible layers above the kidney: fat + muscle (the image shows both)."""
        return self.fat_mm + self.muscle_mm

    @functools.cached_property
    def kidney_center_mm(self) -> np.ndarray:
        return np.array([*self.target_lateral_mm, self.target_depth_mm])

    @functools.cached_property
    def kidney_axes(self) -> np.ndarray:
        """3x3, columns: unit long, width and thickness axes in the subject frame."""
        return _kidney_axes(self.target_angle_deg, self.target_incline_deg, self.target_roll_deg)

    @functools.cached_property
    def best_rotation(self) -> Rotation:
        w, x, y, z = self.best_quat_wxyz
        return Rotation.from_quat([x, y, z, w])


# -- tissue mechanics ------------------------------------------------------------------
COMPRESSIBLE_FRACTION = 0.45  # soft layers compress at most to 55% of their thickness
COMPRESSION_WINDOW = (0.10, 0.24)  # population window of indentation / (fat + muscle)
COMPRESSION_RESIDUAL = 0.06  # sd of the personal log-factor on that window
FRICTION_RANGE = (0.30, 0.40)  # static friction of gel on skin


def indentation_mm(subject: Subject, fz) -> np.ndarray | float:
    """How far the probe compresses the soft layers at contact force ``fz`` (N).

    An exponential stiffening law: initial slope ``stiffness_n_per_mm``, saturating at
    COMPRESSIBLE_FRACTION of fat + muscle.
    """
    limit = COMPRESSIBLE_FRACTION * subject.soft_layers_mm
    f = np.maximum(np.asarray(fz, dtype=np.float64), 0.0)
    out = limit * (1.0 - np.exp(-f / (subject.stiffness_n_per_mm * limit)))
    return float(out) if out.ndim == 0 else out


def compression_ratio(subject: Subject, fz) -> np.ndarray | float:
    """Indentation / (fat + muscle) at force ``fz``: what decides whether the contact is right."""
    out = np.asarray(indentation_mm(subject, fz)) / subject.soft_layers_mm
    return float(out) if out.ndim == 0 else out


def force_for_compression(subject: Subject, ratio) -> np.ndarray | float:
    """The contact force (N) that compresses the soft layers by ``ratio`` (< COMPRESSIBLE_FRACTION)."""
    r = np.clip(np.asarray(ratio, dtype=np.float64), 0.0, COMPRESSIBLE_FRACTION - 1e-6)
    limit = COMPRESSIBLE_FRACTION * subject.soft_layers_mm
    out = -subject.stiffness_n_per_mm * limit * np.log1p(-r / COMPRESSIBLE_FRACTION)
    return float(out) if out.ndim == 0 else out


# -- habitus presets --------------------------------------------------------------------
# (habitus, subcutaneous fat mm, muscle mm above the kidney, fibrosity of the fat)
SUBJECT_PRESETS: tuple[tuple[str, float, float, float], ...] = (
    ("average", 13.0, 16.0, 0.50), ("lean", 7.0, 13.0, 0.35), ("overweight", 21.0, 15.0, 0.55),
    ("athletic", 8.0, 23.0, 0.70), ("obese", 29.0, 14.0, 0.40), ("elderly", 11.0, 10.0, 0.25),
    ("average", 15.0, 18.0, 0.60), ("lean", 6.0, 15.0, 0.45), ("overweight", 19.0, 17.0, 0.30),
    ("athletic", 9.0, 25.0, 0.55), ("obese", 33.0, 13.0, 0.65), ("elderly", 13.0, 9.0, 0.45),
    ("average", 12.0, 14.0, 0.30), ("lean", 8.0, 12.0, 0.60), ("overweight", 23.0, 16.0, 0.75),
    ("athletic", 7.0, 21.0, 0.40), ("obese", 27.0, 16.0, 0.50), ("elderly", 10.0, 11.0, 0.65),
    ("average", 16.0, 15.0, 0.70), ("lean", 7.0, 14.0, 0.25), ("overweight", 20.0, 19.0, 0.45),
    ("athletic", 10.0, 22.0, 0.30), ("obese", 31.0, 15.0, 0.30), ("elderly", 12.0, 12.0, 0.55),
)


def _habitus(index: int, rng) -> tuple[str, float, float, float]:
    """The preset for indices 1..24 (a little personal variation), else a drawn habitus."""
    if index <= len(SUBJECT_PRESETS):
        name, fat, muscle, fib = SUBJECT_PRESETS[index - 1]
        return name, fat * rng.uniform(0.95, 1.05), muscle * rng.uniform(0.95, 1.05), fib
    name = str(rng.choice(["lean", "average", "overweight", "obese", "athletic", "elderly"]))
    fat = {"lean": (6, 9), "average": (11, 16), "overweight": (18, 24), "obese": (26, 34),
           "athletic": (7, 10), "elderly": (10, 14)}[name]
    muscle = {"lean": (12, 16), "average": (14, 18), "overweight": (14, 19), "obese": (12, 16),
              "athletic": (20, 26), "elderly": (9, 12)}[name]
    return name, rng.uniform(*fat), rng.uniform(*muscle), rng.uniform(0.25, 0.75)


def _kidney_axes(angle_deg: float, incline_deg: float, roll_deg: float) -> np.ndarray:
    psi, inc = np.radians(angle_deg), np.radians(incline_deg)
    long_axis = np.array([np.cos(inc) * np.cos(psi), np.cos(inc) * np.sin(psi), np.sin(inc)])
    width0 = np.cross([0.0, 0.0, 1.0], long_axis)
    width0 /= np.linalg.norm(width0)
    thick0 = np.cross(long_axis, width0)
    roll = Rotation.from_rotvec(long_axis * np.radians(roll_deg))
    return np.column_stack([long_axis, roll.apply(width0), roll.apply(thick0)])


def best_view_rotation(window_mm, center_mm, long_axis) -> Rotation:
    """Probe orientation whose image plane holds the kidney's long axis through its centre.

    The beam (+z) aims from the window at the centre; the image's lateral axis (+x) is
    the long axis made perpendicular to the beam, pointing the way of the subject's +x.
    """
    window = np.array([window_mm[0], window_mm[1], 0.0])
    beam = np.asarray(center_mm, dtype=float) - window
    beam /= np.linalg.norm(beam)
    lateral = long_axis - np.dot(long_axis, beam) * beam
    lateral /= np.linalg.norm(lateral)
    if lateral[0] < 0:
        lateral = -lateral
    elevational = np.cross(beam, lateral)
    return Rotation.from_matrix(np.column_stack([lateral, elevational, beam]))


def make_subject(index: int, seed: int = 0) -> Subject:
    """Subject ``index`` (1-based) of population ``seed``; the same arguments give the same subject."""
    if isinstance(index, bool) or not isinstance(index, (int, np.integer)) or index < 1:
        raise ConfigError(f"subject index must be an integer >= 1, got {index!r}")
    rng = np.random.default_rng([int(seed) & 0xFFFFFFFF, int(index), 0x5B7])
    u = rng.uniform
    habitus, fat, muscle, fibrosity = _habitus(int(index), rng)
    skin = u(1.5, 2.5)

    # Everyone is scanned in the same posture, so the kidney sits in about the same place
    # for all: individual differences of the order of the view tolerances, which keeps
    # the probe pose informative across subjects. It lies deeper under thicker layers.
    depth = skin + fat + muscle + u(38.0, 52.0)
    aim_tilt, aim_dir = np.radians(u(7.0, 16.0)), np.radians(u(150.0, 210.0))
    lateral = depth * np.tan(aim_tilt) * np.array([np.cos(aim_dir), np.sin(aim_dir)])
    axes_mm = (u(46.0, 56.0), u(24.0, 30.0), u(19.0, 24.0))
    angle, incline, roll = u(-10.0, 25.0), u(5.0, 20.0), u(-20.0, 20.0)
    axes = _kidney_axes(angle, incline, roll)
    best_offset = u(-2.0, 2.0, size=2)
    center = np.array([lateral[0], lateral[1], depth])
    best = best_view_rotation(best_offset, center, axes[:, 0])
    # Fibrous septa make subcutaneous fat both brighter and stiffer.
    fat_echo = 0.45 + 0.20 * fibrosity + rng.normal(0.0, 0.01)
    stiffness = float(np.clip(0.9 + 0.6 * fibrosity + rng.normal(0.0, 0.04), 0.8, 1.6))
    personal = np.exp(rng.normal(0.0, COMPRESSION_RESIDUAL))
    c_window = (COMPRESSION_WINDOW[0] * personal, COMPRESSION_WINDOW[1] * personal)
    friction = u(*FRICTION_RANGE)
    layers = _Layers(fat + muscle, stiffness)
    force_lo, force_hi = (force_for_compression(layers, c) for c in c_window)

    return Subject(
        index=int(index),
        pseudonym=f"SIM-{int(index):02d}",
        target_depth_mm=float(depth),
        target_lateral_mm=(float(lateral[0]), float(lateral[1])),
        target_axes_mm=tuple(float(a) for a in axes_mm),
        target_angle_deg=float(angle),
        target_incline_deg=float(incline),
        target_roll_deg=float(roll),
        sinus_fraction=(float(u(0.62, 0.72)), float(u(0.36, 0.46))),
        cortex_inner=float(u(0.74, 0.80)),
        medulla_inner=float(u(0.50, 0.56)),
        n_pyramids=int(rng.integers(6, 10)),
        skin_mm=float(skin),
        fat_mm=float(fat),
        muscle_mm=float(muscle),
        fat_echo=float(fat_echo),
        cortex_echo=float(u(0.66, 0.82)),
        stiffness_n_per_mm=stiffness,
        rib_depth_mm=float(u(9.0, 14.0)),
        rib_gap_mm=float(u(14.0, 18.0)),
        rib_angle_deg=float(u(-12.0, 12.0)),
        breathing_mm=float(u(3.0, 6.0)),
        breathing_period_s=float(u(3.5, 5.0)),
        breathing_phase=float(u(0.0, 2.0 * np.pi)),
        best_offset_mm=(float(best_offset[0]), float(best_offset[1])),
        best_quat_wxyz=tuple(float(c) for c in wxyz_from_rotation(best)),
        tolerance_deg=(float(u(5.0, 7.0)), float(u(10.0, 14.0)), float(u(8.0, 12.0))),
        offset_tolerance_mm=float(u(4.0, 6.0)),
        force_window_n=(float(force_lo), float(force_hi)),
        max_shear_n=float(friction * 0.5 * (force_lo + force_hi)),
        habitus=habitus,
        fibrosity=float(fibrosity),
        compression_window=(float(c_window[0]), float(c_window[1])),
        friction=float(friction),
    )


@dataclasses.dataclass(frozen=True)
class _Layers:
    """Just what the mechanics need, before the Subject exists."""

    soft_layers_mm: float
    stiffness_n_per_mm: float


def make_subjects(n: int = 5, seed: int = 0) -> list[Subject]:
    """Subjects 1..n of population ``seed``."""
    if isinstance(n, bool) or not isinstance(n, (int, np.integer)) or n < 1:
        raise ConfigError(f"number of subjects must be an integer >= 1, got {n!r}")
    return [make_subject(i, seed) for i in range(1, int(n) + 1)]
