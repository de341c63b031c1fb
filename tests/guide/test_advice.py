"""The proposal in words: the turn split into tilt (swing off the beam) and twist about it, checked on known rotations."""

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from usdemo.guide import Bound, FunctionScorer, Guide, make_sampler
from usdemo.guide.advice import swing_twist, turn_between, turn_of
from usdemo.guide.geometry import compose
from usdemo.guide.margin import STAY
from usdemo.quaternion import pose_angles

Z = np.array([0.0, 0.0, 1.0])


def _rot(axis, deg):
    return Rotation.from_rotvec(np.radians(deg) * np.asarray(axis, float))


def test_a_rotation_about_the_probes_y_tilts_the_beam_toward_plus_x_in_the_image_plane():
    t = turn_of(_rot([0, 1, 0], 6.2))
    assert t.tilt_deg == pytest.approx(6.2) and t.toward == "+x"
    assert t.pitch_deg == pytest.approx(6.2) and t.roll_deg == pytest.approx(0.0, abs=1e-9)
    assert t.twist_deg == pytest.approx(0.0, abs=1e-9)
    assert t.text() == "tilt 6.2 deg toward +x (pitch +6.2, roll +0.0), no twist"


def test_a_rotation_about_the_probes_x_tilts_the_beam_out_of_the_image_plane():
    t = turn_of(_rot([1, 0, 0], 5.0))
    assert t.toward == "-y" and t.roll_deg == pytest.approx(5.0) and t.pitch_deg == pytest.approx(0.0, abs=1e-9)
    assert turn_of(_rot([1, 0, 0], -5.0)).toward == "+y"
    # the beam tips along omega x z = (omega_y, -omega_x): about (1, -1, 0) it goes toward -x and -y
    diagonal = turn_of(_rot(np.array([1, -1, 0]) / np.sqrt(2), 8.0))
    assert diagonal.toward == "-x-y" and diagonal.roll_deg == pytest.approx(-diagonal.pitch_deg)


def test_a_rotation_about_the_beam_is_twist_only_clockwise_seen_from_the_handle():
    t = turn_of(_rot([0, 0, 1], 30.0))
    assert t.tilt_deg == pytest.approx(0.0, abs=1e-9) and t.toward == ""
    assert t.twist_deg == pytest.approx(30.0)
    assert t.text() == "no tilt, twist 30.0 deg clockwise"
    assert turn_of(_rot([0, 0, 1], -12.5)).text() == "no tilt, twist 12.5 deg anticlockwise"
    # +z into the patient, +x to the right of the image: a positive turn about +z takes +x to +y,
    # which seen from the handle (looking along +z, y = z cross x points down the page) is clockwise
    assert np.allclose(_rot([0, 0, 1], 90.0).apply([1, 0, 0]), [0, 1, 0], atol=1e-12)


@pytest.mark.parametrize(("swing_axis", "swing_deg", "twist_deg"),
                         [([0, 1, 0], 6.0, 3.0), ([1, 0, 0], -9.0, -20.0), ([0.6, 0.8, 0], 4.0, 170.0)])
def test_a_swing_then_a_twist_comes_apart_into_the_same_two(swing_axis, swing_deg, twist_deg):
    move = _rot(swing_axis, swing_deg) * _rot([0, 0, 1], twist_deg)
    t = turn_of(move)
    assert t.tilt_deg == pytest.approx(abs(swing_deg), abs=1e-9)
    assert t.twist_deg == pytest.approx(twist_deg, abs=1e-9)
    sv = np.radians(swing_deg) * np.asarray(swing_axis, float)
    assert (t.roll_deg, t.pitch_deg) == pytest.approx(tuple(np.degrees(sv[:2])), abs=1e-9)


def test_random_moves_split_exactly_and_the_swing_alone_places_the_beam():
    rng = np.random.default_rng(0)
    for v in rng.normal(0, 0.4, (200, 3)):
        move = Rotation.from_rotvec(v)
        swing, twist = swing_twist(move)
        assert np.allclose((swing * twist).as_matrix(), move.as_matrix(), atol=1e-12)
        assert abs(swing.as_rotvec()[2]) < 1e-12  # the swing's axis is perpendicular to the beam
        assert np.allclose(np.cross(twist.as_rotvec(), Z), 0, atol=1e-12)  # the twist's axis is the beam
        assert np.allclose(move.apply(Z), swing.apply(Z), atol=1e-12)  # the twist leaves the beam where it is
        t = turn_of(move)
        tip = np.degrees(np.arccos(np.clip(move.apply(Z) @ Z, -1, 1)))
        assert t.tilt_deg == pytest.approx(tip, abs=1e-6)  # tilt is how far the beam tips
        assert t.tilt_deg == pytest.approx(np.hypot(t.roll_deg, t.pitch_deg), abs=1e-9)
        assert t.total_deg == pytest.approx(np.degrees(np.linalg.norm(v)), abs=1e-9)


def test_the_roll_of_a_move_is_the_change_of_the_roll_every_view_shows():
    """A body-frame turn about the probe's x adds to the z-y-x Euler roll of usdemo.quaternion exactly."""
    now = Rotation.from_euler("ZYX", [40.0, 8.0, -5.0], degrees=True).as_quat(scalar_first=True)
    nxt = compose(now, np.radians([[3.0, 0.0, 0.0]]))[0]
    t = turn_between(now, nxt)
    before, after = pose_angles(np.stack([now, nxt]))
    assert t.roll_deg == pytest.approx(3.0) and after[1] - before[1] == pytest.approx(3.0)


def test_turn_between_is_the_move_in_the_current_probe_frame():
    now = Rotation.from_rotvec([0.3, -0.2, 1.1]).as_quat(scalar_first=True)
    v = np.radians([2.0, -4.0, 7.0])
    a = turn_between(now, compose(now, v[None])[0])
    b = turn_of(Rotation.from_rotvec(v))
    for key in ("tilt_deg", "pitch_deg", "roll_deg", "twist_deg", "total_deg"):
        assert getattr(a, key) == pytest.approx(getattr(b, key), abs=1e-9), key
    assert a.toward == b.toward


def test_the_decision_says_its_proposal_in_words():
    scorer = FunctionScorer(lambda q, w, ctx: 1.0 / (1.0 + np.abs(w[:, 2] - 8.0)))
    d = Guide(scorer, make_sampler("cem"), Bound(), n=50).decide(None, [0.9, 0.1, -0.2, 0.3], [0, 0, 6.0, 0, 0, 0])
    assert d.accepted
    t = d.turn()
    assert d.advice.startswith(t.text()) and d.advice.endswith(f"Fz 6.0 -> {d.proposed.wrench[2]:.1f} N")
    assert d.to_dict()["turn"]["tilt_deg"] == pytest.approx(t.tilt_deg, abs=1e-4)
    still = Guide(FunctionScorer(lambda q, w, ctx: np.zeros(len(q))), make_sampler("cem"), Bound(), n=20)
    d = still.decide(None, [1, 0, 0, 0], [0, 0, 6.0, 0, 0, 0])
    assert d.advice == STAY == "stay: no better pose within reach"
    assert d.to_dict()["turn"]["total_deg"] == 0.0
