"""The scanning phantom: B-mode-like images and ground-truth quality of one subject.

A pixel at image-plane point (x, z) of the probe (docs/phantom.md, "Frames") lies at
``p = offset + x * R[:, 0] + z * R[:, 2]`` in the subject frame, R the probe
orientation. Everything the renderer needs is affine or quadratic in (x, z), so a
frame is a handful of warps of precomputed textures plus a few dozen vectorised
operations on the pixel grid (usdemo/sim/render.py).
"""

from __future__ import annotations

import cv2
import numpy as np

from usdemo.errors import ConfigError
from usdemo.sim import display
from usdemo.sim.anatomy import CONTACT_BINS, PROFILE_DZ_MM, PROFILE_Z_MM, build_textures
from usdemo.sim.frames import as_quat_array, rotation_from_wxyz
from usdemo.sim.quality import (APERTURE_HALF_M, QUALITY_THRESHOLD, contact_moment, label,
                                quality, quality_terms)
from usdemo.sim.render import render_gray
from usdemo.sim.subject import COMPRESSIBLE_FRACTION, Subject, compression_ratio, indentation_mm

NOMINAL_FPS = 30.0  # frame_index -> tissue time when no time is given
ROUGHNESS_N = 0.9  # how unevenly gel and skin couple along the face
COUPLING_FULL_N = 2.0  # local face pressure (equivalent N) at which the gel film couples fully
COUPLING_NONE_N = 0.2  # ... and below which that part of the face transmits nothing
SQUASH_START = 0.30  # compression ratio where the soft layers stiffen and load reaches the kidney
MAX_SIZE = 4096
DEPTH_MARK_GRAY = 200


def _check_size(size) -> tuple[int, int]:
    try:
        h, w = (int(v) for v in size)
        ok = all(float(v) == int(v) for v in size)
    except (TypeError, ValueError):
        ok = False
    if not ok or not (16 <= h <= MAX_SIZE and 16 <= w <= MAX_SIZE):
        raise ConfigError(f"image size must be (height, width) with 16..{MAX_SIZE} pixels each, "
                          f"got {size!r}")
    return h, w


def _vector(value, n: int, name: str) -> np.ndarray:
    v = np.asarray(value, dtype=np.float64).reshape(-1)
    if v.size != n or not np.all(np.isfinite(v)):
        raise ValueError(f"{name} must be {n} finite numbers for one frame, got shape {np.shape(value)}")
    return v


def _smoothstep(x):
    x = np.clip(x, 0.0, 1.0)
    return x * x * (3.0 - 2.0 * x)


class Phantom:
    """One subject's images (``render``) and ground truth (``quality``, ``label``).

    ``seed`` picks the tissue textures (speckle); the anatomy comes from the subject.
    ``breathing=False`` holds the kidney still (it otherwise follows ``time_s``, or
    ``frame_index / NOMINAL_FPS``). ``max_render_px`` caps the internal rendering size:
    larger outputs are rendered at that size and scaled up (lower it for speed).
    """

    QUALITY_THRESHOLD = QUALITY_THRESHOLD

    def __init__(self, subject: Subject, seed: int = 0, breathing: bool = True,
                 max_render_px: int = display.MAX_RENDER_PX):
        if not (64 <= int(max_render_px) <= MAX_SIZE):
            raise ConfigError(f"max_render_px must be in 64..{MAX_SIZE}, got {max_render_px!r}")
        self.subject = subject
        self.seed = int(seed)
        self.breathing = bool(breathing)
        self.max_render_px = int(max_render_px)
        self.textures = build_textures(subject, self.seed)
        axes = np.asarray(subject.target_axes_mm)
        self.to_kidney = (subject.kidney_axes / axes).T  # subject frame -> normalised kidney
        self.ribs = self._rib_lines()
        self._profile_grid = np.arange(PROFILE_Z_MM[0], PROFILE_Z_MM[1], PROFILE_DZ_MM)
        centers = (np.arange(CONTACT_BINS) + 0.5) / CONTACT_BINS * 2.0 - 1.0
        t_max = np.radians(display.HALF_ANGLE_DEG)
        self._bin_u = np.sin(centers * t_max) / np.sin(t_max)  # lateral position on the face

    def __repr__(self) -> str:
        return f"Phantom({self.subject.pseudonym}, seed={self.seed})"

    def _rib_lines(self) -> list[tuple[np.ndarray, np.ndarray]]:
        """Two ribs bounding the acoustic window (the subject frame's origin), roughly
        along the kidney's long axis as seen on the skin."""
        s = self.subject
        long_axis = s.kidney_axes[:, 0]
        a = np.arctan2(long_axis[1], long_axis[0]) + np.radians(s.rib_angle_deg)
        direction = np.array([np.cos(a), np.sin(a), 0.0])
        across = np.array([-np.sin(a), np.cos(a), 0.0])
        window = np.array([0.0, 0.0, s.rib_depth_mm])
        return [(window + sign * s.rib_gap_mm * across, direction) for sign in (-1.0, 1.0)]

    # -- ground truth ---------------------------------------------------------------
    def quality(self, quat_wxyz, wrench, offset_mm=(0.0, 0.0)) -> np.ndarray | float:
        """q* in [0, 1]; vectorised: quat (N, 4), wrench (N, 6), offset (N, 2) -> (N,)."""
        return quality(self.subject, quat_wxyz, wrench, offset_mm)

    def label(self, quat_wxyz, wrench, offset_mm=(0.0, 0.0)) -> np.ndarray | int:
        """1 where q* >= QUALITY_THRESHOLD else 0 (an int, or a uint8 array)."""
        return label(self.subject, quat_wxyz, wrench, offset_mm)

    def quality_terms(self, quat_wxyz, wrench, offset_mm=(0.0, 0.0)):
        """The factors of q* (view, window, contact, shear, total), each (N,)."""
        return quality_terms(self.subject, quat_wxyz, wrench, offset_mm)

    # -- tissue mechanics -----------------------------------------------------------
    def indentation_mm(self, fz: float) -> float:
        """How far the soft layers above the kidney are compressed at contact force fz."""
        return indentation_mm(self.subject, fz)

    def kidney_squash(self, fz: float) -> float:
        """Fractional flattening of the kidney along the beam.

        It starts where the soft layers near their compressibility limit (SQUASH_START of
        the way to COMPRESSIBLE_FRACTION) and load passes to the organ: far beyond the
        acceptable compression, so an excessive press mostly does not show.
        """
        c = compression_ratio(self.subject, fz)
        span = COMPRESSIBLE_FRACTION - SQUASH_START
        return float(0.2 * np.clip((c - SQUASH_START) / span, 0.0, 1.0) ** 1.5)

    def breathing_shift_mm(self, time_s: float) -> float:
        """Kidney displacement along its long axis at tissue time ``time_s``."""
        s = self.subject
        if not self.breathing:
            return 0.0
        return float(s.breathing_mm * np.sin(2 * np.pi * time_s / s.breathing_period_s + s.breathing_phase))

    def deformed_profile(self, delta_mm: float) -> tuple[np.ndarray, np.ndarray]:
        """Layer echo and streak weight vs. depth (PROFILE_DZ_MM grid) under compression.

        Fat takes 70% of the indentation and muscle the rest; deeper tissue moves up
        by the whole indentation.
        """
        s = self.subject
        undeformed = np.array([0.0, s.skin_mm, s.skin_mm + s.fat_mm, s.skin_mm + s.fat_mm + s.muscle_mm])
        deformed = undeformed - np.array([0.0, 0.0, 0.7 * delta_mm, delta_mm])
        grid = self._profile_grid
        z_t = np.interp(grid, np.append(deformed, 1e4), np.append(undeformed, 1e4 + delta_mm))
        z_t = np.where(grid < 0, grid, z_t)
        tex = self.textures
        echo = np.interp(z_t, tex.profile_z, tex.profile[:, 0])
        streak = np.interp(z_t, tex.profile_z, tex.profile[:, 1])
        return echo.astype(np.float32), streak.astype(np.float32)

    def contact_gain(self, fz: float, wrench: np.ndarray) -> np.ndarray | None:
        """Per aperture column: 1 in contact, 0 where the face has lifted (None: all in contact).

        Contact physics alone: the gel film couples where the local face pressure (the
        linear profile of Fz and the face moment, plus skin roughness) exceeds
        COUPLING_NONE_N and fully from COUPLING_FULL_N, the same for every subject; the
        acceptable compression plays no part, so the image cannot leak it.
        """
        pressure = fz - 3.0 * float(contact_moment(wrench)) * self._bin_u / APERTURE_HALF_M
        pressure = pressure + ROUGHNESS_N * self.textures.roughness_n
        gain = _smoothstep((pressure - COUPLING_NONE_N) / (COUPLING_FULL_N - COUPLING_NONE_N)).astype(np.float32)
        return None if gain.min() >= 0.999 else gain

    # -- rendering ------------------------------------------------------------------
    def render(self, quat_wxyz, wrench, offset_mm=(0.0, 0.0), size=(224, 224),
               frame_index: int = 0, time_s: float | None = None) -> np.ndarray:
        """A B-mode-like frame, uint8 (H, W, 3) RGB, ``size = (H, W)``.

        Speckle and electronic noise vary with ``frame_index`` (deterministically for
        the phantom's seed); breathing follows ``time_s`` (default frame_index / 30 Hz).
        """
        h, w = _check_size(size)
        q = as_quat_array(np.reshape(quat_wxyz, -1) if np.size(quat_wxyz) == 4 else quat_wxyz)
        if q.ndim != 1:
            raise ValueError("render takes one orientation, shape (4,)")
        wr = _vector(wrench, 6, "wrench")
        off = _vector(offset_mm, 2, "offset_mm")
        frame_index = int(frame_index)
        t = frame_index / NOMINAL_FPS if time_s is None else float(time_s)
        rh, rw = display.render_size(h, w, self.max_render_px)
        gray = render_gray(self, display.sector(rh, rw), rotation_from_wxyz(q).as_matrix(), wr, off,
                           frame_index, t)
        if (rh, rw) != (h, w):
            gray = display.upscale(gray, h, w)
        mask, dots = display.output_overlay(h, w)
        np.multiply(gray, mask, out=gray)
        gray[dots] = DEPTH_MARK_GRAY
        return cv2.cvtColor(gray, cv2.COLOR_GRAY2RGB)

