"""A proposal in words: the turn split into tilt and twist, the force, or "stay".

A proposed orientation is ``R' = R_t * exp(v)`` (usdemo/guide/geometry.py): the move
``exp(v)`` is a rotation in the probe frame, whose +z is the beam (into the patient), +x
the image's lateral axis (columns left to right) and +y out of the image plane
(docs/phantom.md). The move is split, with scipy's Rotation, into a *swing* about an axis
perpendicular to the beam and a *twist* about the beam, ``exp(v) = swing * twist``
(swing-twist decomposition). The beam ends where the swing alone sends it, since the
twist leaves it in place; so:

- **tilt**: the swing's angle, how far the beam axis tips, with the side it tips
  toward (+x, -y, +x+y, ...) and its two parts in usdemo.quaternion's names: *pitch*
  about the probe's y (the beam swings within the image plane, toward +x for positive
  pitch) and *roll* about its x (the beam leaves the image plane, toward -y for positive
  roll). These are what the IMU references to gravity;
- **twist**: the rotation about the beam, clockwise seen from the handle (looking along
  the beam) for a positive angle. About a near-vertical beam this is a change of
  heading, which a 6-axis IMU does not reference: it drifts.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np
from scipy.spatial.transform import Rotation

from usdemo.guide.geometry import rotation
from usdemo.guide.margin import STAY

BEAM_AXIS = np.array([0.0, 0.0, 1.0])
SHOWN_DEG = 0.05  # an angle below this reads as none (the text has one decimal)
_SIDES = ("+x", "+x+y", "+y", "-x+y", "-x", "-x-y", "-y", "+x-y")


def swing_twist(move: Rotation, axis=BEAM_AXIS) -> tuple[Rotation, Rotation]:
    """``move = swing * twist`` with ``twist`` about ``axis`` and ``swing`` about an axis
    perpendicular to it. A half-turn swing (no twist defined) gives the identity twist."""
    axis = np.asarray(axis, np.float64) / np.linalg.norm(axis)
    q = move.as_quat(scalar_first=True)
    along = np.dot(q[1:], axis) * axis
    twist_q = np.concatenate([[q[0]], along])
    norm = np.linalg.norm(twist_q)
    twist = Rotation.identity() if norm < 1e-12 else Rotation.from_quat(twist_q / norm, scalar_first=True)
    return move * twist.inv(), twist


@dataclasses.dataclass(frozen=True)
class Turn:
    """A probe-frame move as tilt and twist (module docstring), degrees."""

    tilt_deg: float  # the swing's angle, >= 0
    toward: str  # the side the beam tips toward ("" for no tilt)
    pitch_deg: float  # the swing about the probe's y (beam toward +x when positive)
    roll_deg: float  # the swing about the probe's x (beam toward -y when positive)
    twist_deg: float  # about the beam, in [-180, 180]; positive clockwise seen from the handle
    total_deg: float  # the geodesic angle of the whole move

    def text(self) -> str:
        tilt = (f"tilt {self.tilt_deg:.1f} deg toward {self.toward} (pitch {self.pitch_deg:+.1f}, "
                f"roll {self.roll_deg:+.1f})" if self.tilt_deg >= SHOWN_DEG else "no tilt")
        if abs(self.twist_deg) < SHOWN_DEG:
            return f"{tilt}, no twist"
        return f"{tilt}, twist {abs(self.twist_deg):.1f} deg {'clockwise' if self.twist_deg > 0 else 'anticlockwise'}"

    def to_dict(self) -> dict:
        return {"tilt_deg": round(self.tilt_deg, 4), "toward": self.toward, "pitch_deg": round(self.pitch_deg, 4),
                "roll_deg": round(self.roll_deg, 4), "twist_deg": round(self.twist_deg, 4),
                "total_deg": round(self.total_deg, 4)}


def turn_of(move: Rotation) -> Turn:
    """The tilt and twist of a probe-frame move ``exp(v)``."""
    swing, twist = swing_twist(move)
    sv = swing.as_rotvec()
    tilt = math.degrees(float(np.linalg.norm(sv)))
    tq = twist.as_quat(scalar_first=True)
    tq = tq if tq[0] >= 0 else -tq  # w >= 0: the half angle in [-90, 90] deg, the twist in [-180, 180]
    twist_deg = math.degrees(2.0 * math.atan2(float(np.dot(tq[1:], BEAM_AXIS)), float(tq[0])))
    toward = ""
    if tilt >= SHOWN_DEG:
        beam = swing.apply(BEAM_AXIS)
        sector = int(round(math.atan2(beam[1], beam[0]) / (math.pi / 4))) % 8
        toward = _SIDES[sector]
    return Turn(tilt, toward, math.degrees(float(sv[1])), math.degrees(float(sv[0])), twist_deg,
                math.degrees(float(move.magnitude())))


def turn_between(quat_now, quat_next) -> Turn:
    """The turn from orientation ``quat_now`` to ``quat_next`` (wxyz), in the probe frame of ``quat_now``."""
    return turn_of(rotation(quat_now).inv() * rotation(quat_next))


def advice(decision) -> str:
    """The proposal of a Decision in words: the turn and the force, or :data:`STAY`."""
    if not decision.accepted:
        return STAY
    cur, prop = decision.current, decision.proposed
    turn = turn_between(cur.quat_wxyz, prop.quat_wxyz)
    return f"{turn.text()}, Fz {cur.wrench[2]:.1f} -> {prop.wrench[2]:.1f} N"
