"""The closed loop's world: every call guide-eval makes into the phantom (usdemo.sim) is here.

Only the phantom's public calls are used (``make_subject``, ``Phantom``, ``.render``,
``.quality``, ``demonstrate``), so a new phantom plugs in by changing this module alone.

Starts (``start``): a good view the simulated sonographer reached (q* >= 0.7 in her
demonstration of this subject), then spoiled

- ``pose``: turned by 12-25 degrees about a random axis (probe frame);
- ``force``: pressed 3-6 N less (not below 0) or 4-8 N more;
- ``both``: both of these;

and, for every kind, slid on the skin by N(0, 2.5 mm) per axis: a slide no sensor
reports, so no proposal of pose and force can undo it (a start it makes hopeless is
counted unreachable). A start must be bad (q* < 0.5); kinds come in turn.

Execution (``execute``): the hand reaches the proposal with a tremor of N(0, 1 deg) per
axis, overshoots the force change by N(10 %, 10 %), adds N(0, 0.15 N) per force axis and
N(0, 0.003 N*m) per torque axis, and slides N(0, 0.3 mm) per axis while moving.
"""

from __future__ import annotations

import dataclasses

import numpy as np
from scipy.spatial.transform import Rotation

from usdemo.errors import ConfigError

START_KINDS = ("pose", "force", "both")
GOOD_ANCHOR_Q = 0.7
POSE_SPOIL_DEG = (12.0, 25.0)
SOFTER_N, HARDER_N = (3.0, 6.0), (4.0, 8.0)
SLIDE_MM = 2.5
TREMOR_DEG, OVERSHOOT, OVERSHOOT_SD = 1.0, 0.10, 0.10
FORCE_NOISE_N, TORQUE_NOISE_NM, MOVE_SLIDE_MM = 0.15, 0.003, 0.3
START_DISTRIBUTION = (
    f"a good demonstrated view (q* >= {GOOD_ANCHOR_Q}) spoiled by pose ({POSE_SPOIL_DEG[0]:g}-{POSE_SPOIL_DEG[1]:g} deg "
    f"about a random axis), force ({SOFTER_N[0]:g}-{SOFTER_N[1]:g} N softer or {HARDER_N[0]:g}-{HARDER_N[1]:g} N harder) "
    f"or both, in turn, plus an unreported slide of N(0, {SLIDE_MM:g} mm) per skin axis; q* < 0.5 at the start"
)
EXECUTION_NOISE = (
    f"tremor N(0, {TREMOR_DEG:g} deg) per axis, force change overshoot N({OVERSHOOT:.0%}, {OVERSHOOT_SD:.0%}), "
    f"N(0, {FORCE_NOISE_N:g} N) per force axis, N(0, {TORQUE_NOISE_NM:g} N*m) per torque axis, "
    f"slide N(0, {MOVE_SLIDE_MM:g} mm) per skin axis per move"
)


@dataclasses.dataclass(frozen=True)
class TrueState:
    """The probe's whole state: what the sensors see plus where it sits on the skin."""

    quat_wxyz: np.ndarray
    wrench: np.ndarray
    offset_mm: np.ndarray
    kind: str = ""


def _rot(q) -> Rotation:
    return Rotation.from_quat(np.asarray(q, dtype=np.float64), scalar_first=True)


def _quat(r: Rotation) -> np.ndarray:
    q = r.as_quat(scalar_first=True)
    return q * (1.0 if q[0] >= 0 else -1.0)


class PhantomEnv:
    """One simulated subject to guide on. ``frame_size`` is (height, width) of the video."""

    THRESHOLD = 0.5

    def __init__(self, subject: int, seed: int = 0, frame_size=(240, 320), demo_seconds: float = 120.0):
        from usdemo.sim import Phantom, demonstrate, make_subject

        self.subject = make_subject(int(subject))
        self.pseudonym = self.subject.pseudonym
        self.phantom = Phantom(self.subject, seed=seed)
        self.frame_size = tuple(int(v) for v in frame_size)
        demo = demonstrate(self.subject, demo_seconds, seed=seed)
        states = demo.state_at(np.arange(0.5, demo_seconds - 0.5, 0.1))
        q = self.phantom.quality(states.quat_wxyz, states.wrench, states.offset_mm)
        good = np.flatnonzero(q >= GOOD_ANCHOR_Q)
        if not len(good):
            raise ConfigError(f"the demonstration of {self.pseudonym} never reached q* >= {GOOD_ANCHOR_Q}: no good view to start from")
        self._anchors = (states.quat_wxyz[good], states.wrench[good], states.offset_mm[good])
        self._demonstrated = (states.quat_wxyz, states.wrench, q)
        self._frames = 0

    def demonstrated(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """The sonographer's demonstration of this subject at 10 Hz: quats, wrenches, q*."""
        return self._demonstrated

    def quality(self, quats, wrenches, offset_mm) -> np.ndarray:
        """q* of K candidates at one skin position: (K,)."""
        quats, wrenches = np.atleast_2d(quats), np.atleast_2d(wrenches)
        offs = np.broadcast_to(np.asarray(offset_mm, dtype=np.float64), (len(quats), 2))
        return np.atleast_1d(self.phantom.quality(quats, wrenches, offs))

    def q_star(self, state: TrueState) -> float:
        return float(self.quality(state.quat_wxyz, state.wrench, state.offset_mm)[0])

    def render(self, state: TrueState) -> np.ndarray:
        """The frame the probe shows now, (H, W, 3) uint8 RGB; speckle changes frame to frame."""
        self._frames += 1
        return self.phantom.render(state.quat_wxyz, state.wrench, state.offset_mm, size=self.frame_size,
                                   frame_index=self._frames)

    def start(self, kind: str, rng: np.random.Generator, tries: int = 200) -> TrueState:
        """A bad start of ``kind`` (see the module's docstring)."""
        if kind not in START_KINDS:
            raise ConfigError(f"unknown start kind {kind!r}: choose one of {', '.join(START_KINDS)}")
        quats, wrenches, offsets = self._anchors
        for _ in range(tries):
            i = int(rng.integers(len(quats)))
            quat, wrench = quats[i].copy(), wrenches[i].copy()
            offset = offsets[i] + rng.normal(0.0, SLIDE_MM, 2)
            if kind in ("pose", "both"):
                axis = rng.standard_normal(3)
                axis /= np.linalg.norm(axis)
                angle = np.radians(rng.uniform(*POSE_SPOIL_DEG))
                quat = _quat(_rot(quat) * Rotation.from_rotvec(axis * angle))
            if kind in ("force", "both"):
                if rng.random() < 0.5:
                    wrench[2] = max(0.0, wrench[2] - rng.uniform(*SOFTER_N))
                else:
                    wrench[2] = wrench[2] + rng.uniform(*HARDER_N)
            state = TrueState(quat, wrench, offset, kind)
            if self.q_star(state) < self.THRESHOLD:
                return state
        raise ConfigError(f"could not make a bad {kind} start on {self.pseudonym} in {tries} tries")

    def good_start(self, rng: np.random.Generator, tries: int = 200) -> TrueState:
        """A good view as a probe may already hold it: a good demonstrated view (q* >= GOOD_ANCHOR_Q) with the
        same unreported slide as :meth:`start`'s, kept only while q* stays >= THRESHOLD."""
        quats, wrenches, offsets = self._anchors
        for _ in range(tries):
            i = int(rng.integers(len(quats)))
            state = TrueState(quats[i].copy(), wrenches[i].copy(), offsets[i] + rng.normal(0.0, SLIDE_MM, 2), "good")
            if self.q_star(state) >= self.THRESHOLD:
                return state
        raise ConfigError(f"could not make a good start on {self.pseudonym} in {tries} tries")

    def execute(self, state: TrueState, quat_wxyz, wrench, rng: np.random.Generator, noise: bool = True) -> TrueState:
        """Move to the proposal as a hand does (no noise where ``noise`` is False)."""
        target_q, target_w = np.asarray(quat_wxyz, dtype=np.float64), np.asarray(wrench, dtype=np.float64)
        if not noise:
            return TrueState(target_q.copy(), target_w.copy(), state.offset_mm.copy(), state.kind)
        moved = not (np.allclose(target_q, state.quat_wxyz) and np.allclose(target_w, state.wrench))
        tremor = Rotation.from_rotvec(rng.normal(0.0, np.radians(TREMOR_DEG), 3))
        quat = _quat(_rot(target_q) * tremor)
        change = target_w - state.wrench
        new_w = state.wrench + change * (1.0 + rng.normal(OVERSHOOT, OVERSHOOT_SD))
        new_w[:3] += rng.normal(0.0, FORCE_NOISE_N, 3)
        new_w[3:] += rng.normal(0.0, TORQUE_NOISE_NM, 3)
        new_w[2] = max(new_w[2], 0.0)
        offset = state.offset_mm + (rng.normal(0.0, MOVE_SLIDE_MM, 2) if moved else 0.0)
        return TrueState(quat, new_w, offset, state.kind)
