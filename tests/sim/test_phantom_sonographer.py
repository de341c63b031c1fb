"""The simulated sonographer: trajectories, label balance and the periodic motion."""

import cv2
import numpy as np
import pytest

from usdemo.errors import ConfigError
from usdemo.sim import (GOOD_FRACTION_TARGET, Phantom, ProbeState, demonstrate, make_subject,
                        make_subjects, periodic_motion)
from usdemo.sim.display import sector
from usdemo.sim.quality import quality_terms


@pytest.fixture(scope="module")
def demo():
    return demonstrate(make_subject(1), 40.0, seed=3)


def test_demonstrations_are_deterministic():
    s = make_subject(2)
    a, b = demonstrate(s, 12.0, seed=5), demonstrate(s, 12.0, seed=5)
    t = np.linspace(0, 12.0, 997)
    sa, sb = a.state_at(t), b.state_at(t)
    for field in ("quat_wxyz", "wrench", "offset_mm"):
        assert np.array_equal(getattr(sa, field), getattr(sb, field))
    assert a.phases == b.phases
    assert not np.array_equal(demonstrate(s, 12.0, seed=6).state_at(t).wrench, sa.wrench)


def test_state_at_is_vectorised_and_agrees_with_scalar_calls(demo):
    t = np.array([0.0, 0.0004, 1.2345, 17.5, 39.9999, 40.0])
    st = demo.state_at(t)
    assert isinstance(st, ProbeState)
    assert st.quat_wxyz.shape == (6, 4) and st.wrench.shape == (6, 6) and st.offset_mm.shape == (6, 2)
    for i, ti in enumerate(t):
        one = demo.state_at(float(ti))
        assert one.quat_wxyz.shape == (4,) and one.wrench.shape == (6,) and one.offset_mm.shape == (2,)
        assert np.allclose(one.quat_wxyz, st.quat_wxyz[i], atol=1e-12)
        assert np.allclose(one.wrench, st.wrench[i], atol=1e-12)
        assert np.allclose(one.offset_mm, st.offset_mm[i], atol=1e-12)
    grid = demo.state_at(t.reshape(2, 3))
    assert grid.quat_wxyz.shape == (2, 3, 4)


def test_states_are_physical_and_within_bounds(demo):
    _, st = demo.sample(200.0)
    assert np.allclose(np.linalg.norm(st.quat_wxyz, axis=1), 1.0, atol=1e-9)
    assert np.all(st.quat_wxyz[:, 0] >= 0)  # canonical, as the IMU protocol sends it
    assert np.all(st.wrench[:, 2] >= 0)  # the probe only pushes
    assert np.all(np.abs(st.offset_mm) < 10.0)  # slides a few millimetres
    assert np.all(np.isfinite(st.wrench))


def test_starts_vertical_above_the_target_without_contact(demo):
    st = demo.state_at(0.0)
    assert np.allclose(st.quat_wxyz, [1, 0, 0, 0], atol=0.01)
    assert st.wrench[2] < 0.3 and np.allclose(st.offset_mm, 0.0, atol=0.5)
    assert demo.phases[0][2] == "place"


def test_motion_is_smooth_at_the_force_sensor_rate(demo):
    t = np.arange(0.0, demo.duration_s, 1.0 / 7000.0)
    st = demo.state_at(t)
    dq = np.abs(np.diff(st.quat_wxyz, axis=0)).max()
    df = np.abs(np.diff(st.wrench[:, :3], axis=0)).max()
    assert dq < 2e-3 and df < 0.05


def test_explores_with_large_tilts_holds_good_views_and_varies_force():
    s = make_subject(4)
    d = demonstrate(s, 120.0, seed=1)
    _, st = d.sample(30.0)
    tilt = np.degrees(2 * np.arccos(np.clip(st.quat_wxyz[:, 0], -1, 1)))
    assert tilt.max() > 20.0
    names = {name for _, _, name in d.phases}
    assert {"place", "explore", "approach", "hold"} <= names
    lo, hi = s.force_window_n
    fz = st.wrench[:, 2]
    assert np.mean(fz < lo) > 0.01 and np.mean(fz > hi) > 0.02  # too soft and too hard lapses
    span = np.ptp(st.offset_mm, axis=0)
    assert np.all(span > 2.0)


def test_good_share_comes_from_what_she_sees():
    """Her good share is measured (docs/results.md reports it per subject), not steered:
    with eyes that see nothing she never settles on a better view than the textbook one."""
    from usdemo.sim import perception

    s = make_subject(4)  # the textbook starting view misses this subject's kidney
    _, st = demonstrate(s, 40.0, seed=4).sample(30.0)
    seeing = (quality_terms(s, st.quat_wxyz, st.wrench, st.offset_mm).total >= 0.5).mean()
    blind = perception.Eyes.score_image
    try:
        perception.Eyes.score_image = lambda self, image: 0.0
        _, st = demonstrate(s, 40.0, seed=4).sample(30.0)
    finally:
        perception.Eyes.score_image = blind
    unseeing = (quality_terms(s, st.quat_wxyz, st.wrench, st.offset_mm).total >= 0.5).mean()
    assert seeing > unseeing + 0.25, (seeing, unseeing)
    assert 0.35 <= GOOD_FRACTION_TARGET <= 0.40


def test_force_alone_makes_a_share_of_the_bad_frames():
    s = make_subject(3)
    _, st = demonstrate(s, 120.0, seed=0).sample(30.0)
    terms = quality_terms(s, st.quat_wxyz, st.wrench, st.offset_mm)
    assert terms.force_only_bad.mean() > 0.03


def test_time_outside_the_demonstration_is_refused(demo):
    for bad in (-0.01, 40.01, np.nan):
        with pytest.raises(ValueError, match=r"time must lie in \[0, 40\] s"):
            demo.state_at(bad)
    with pytest.raises(ValueError, match=r"times must lie in \[0, 40\] s"):
        demo.state_at(np.array([1.0, 41.0]))


@pytest.mark.parametrize("duration", [0.0, -1.0, 1e6, "x"])
def test_bad_duration_is_a_config_error(duration):
    with pytest.raises(ConfigError, match="duration"):
        demonstrate(make_subject(1), duration)


def test_short_demonstrations_work():
    d = demonstrate(make_subject(1), 0.05)
    assert d.state_at(0.05).wrench.shape == (6,)


def _kidney_column(subject, size):
    """Row and column where the kidney centre appears in the best view."""
    geo = sector(size, size)
    rel = subject.best_rotation.inv().apply(subject.kidney_center_mm - [*subject.best_offset_mm, 0.0])
    col = int(round((rel[0] - geo.x0_mm) / geo.mm_per_px))
    row = int(round((rel[2] - geo.z0_mm) / geo.mm_per_px))
    return row, col


def _lateral_shift(frames, row, col):
    """Sideways shift of the kidney in each frame against the first (pixels), by template matching."""
    blur = [cv2.GaussianBlur(f[..., 0].astype(np.float32), (0, 0), 3.0) for f in frames]
    rows = slice(row - 20, row + 20)
    template = blur[0][rows, col - 35:col + 35]
    shifts = []
    for b in blur:
        score = cv2.matchTemplate(b[rows, col - 55:col + 55], template, cv2.TM_CCOEFF_NORMED)[0]
        shifts.append(int(np.argmax(score)) - 20)
    return np.array(shifts)


def test_periodic_motion_moves_the_image_sideways_with_the_angle():
    s = make_subject(2)
    freq, amp = 0.8, 8.0
    d = periodic_motion(s, 5.0, freq_hz=freq, amplitude_deg=amp, seed=1)
    assert d.kind == "periodic"
    ph = Phantom(s, breathing=False)
    t = np.arange(0.0, 2.5, 1.0 / 20.0)
    st = d.state_at(t)
    frames = [ph.render(q, w, o, size=(160, 160), frame_index=i)
              for i, (q, w, o) in enumerate(zip(st.quat_wxyz, st.wrench, st.offset_mm))]
    shift = _lateral_shift(frames, *_kidney_column(s, 160))
    angle = np.sin(2 * np.pi * freq * t)
    assert abs(np.corrcoef(shift, angle)[0, 1]) > 0.9
    assert np.ptp(shift) > 5.0
    lo, hi = s.force_window_n
    assert np.all((st.wrench[:, 2] > lo) & (st.wrench[:, 2] < hi))


def test_periodic_motion_arguments_are_checked():
    s = make_subject(1)
    with pytest.raises(ConfigError, match="frequency"):
        periodic_motion(s, 5.0, freq_hz=0.0)
    with pytest.raises(ConfigError, match="axis"):
        periodic_motion(s, 5.0, axis="sideways")
    with pytest.raises(ConfigError, match="amplitude"):
        periodic_motion(s, 5.0, amplitude_deg=90.0)
