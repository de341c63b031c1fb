"""Rendering: sizes, determinism, and that the image follows pose, offset and force."""

import cv2
import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from usdemo.errors import ConfigError
from usdemo.sim import Phantom, make_subject
from usdemo.sim.display import output_overlay, sector


@pytest.fixture(scope="module")
def phantom():
    return Phantom(make_subject(1), seed=0, breathing=False)


def _pose(ph, axis=None, deg=0.0):
    s = ph.subject
    rot = s.best_rotation
    if axis is not None:
        rot = rot * Rotation.from_rotvec(np.radians(deg) * np.eye(3)[axis])
    return np.roll(rot.as_quat(), 1), np.asarray(s.best_offset_mm)


def _wrench(fz):
    return np.array([0.0, 0.0, fz, 0.0, 0.0, 0.0])


def _mid(ph):
    return float(np.mean(ph.subject.force_window_n))


def _blur(img):
    return cv2.GaussianBlur(img[..., 0].astype(np.float32), (0, 0), 3.0)


def _change(a, b):
    return float(np.mean(np.abs(_blur(a) - _blur(b))))


@pytest.mark.parametrize("size", [(224, 224), (480, 640), (1080, 1920), (100, 300), (301, 97)])
def test_any_size_gives_uint8_rgb_grey_with_black_outside(phantom, size):
    q, o = _pose(phantom)
    img = phantom.render(q, _wrench(_mid(phantom)), o, size=size)
    assert img.shape == (*size, 3) and img.dtype == np.uint8
    assert np.array_equal(img[..., 0], img[..., 1]) and np.array_equal(img[..., 0], img[..., 2])
    assert img[0, 0].max() == 0 and img[-1, 0].max() == 0  # corners are outside the sector
    assert img[img.shape[0] // 2, img.shape[1] // 2].max() > 0
    assert img[..., 0][img[..., 0] > 0].mean() > 40  # and the sector is not empty


def test_same_arguments_give_identical_bytes():
    s = make_subject(3)
    a, b = Phantom(s, seed=4), Phantom(s, seed=4)
    q, o = _pose(a, 0, 3.0)
    w = [0.3, -0.2, 7.0, 0.01, 0.02, 0.0]
    assert a.render(q, w, o, frame_index=17).tobytes() == b.render(q, w, o, frame_index=17).tobytes()
    other = Phantom(s, seed=5).render(q, w, o, frame_index=17)
    assert other.tobytes() != a.render(q, w, o, frame_index=17).tobytes()


def test_speckle_varies_with_frame_index_but_the_anatomy_does_not(phantom):
    q, o = _pose(phantom)
    w = _wrench(_mid(phantom))
    f0, f1, f30 = (phantom.render(q, w, o, frame_index=i) for i in (0, 1, 30))
    assert f0.tobytes() != f1.tobytes()
    raw = float(np.mean(np.abs(f0.astype(float) - f30.astype(float))))
    assert _change(f0, f30) < 0.35 * raw  # the difference is fine-grained speckle, not structure


def test_small_tilt_makes_a_small_change_large_tilt_a_large_one(phantom):
    w = _wrench(_mid(phantom))
    q, o = _pose(phantom)
    base = phantom.render(q, w, o)
    for axis in (0, 1):
        changes = []
        for d in (0.25, 1.0, 4.0, 12.0):
            qt, _ = _pose(phantom, axis, d)
            changes.append(_change(base, phantom.render(qt, w, o)))
        assert changes[0] < changes[1] < changes[2] < changes[3], (axis, changes)
        assert changes[0] < 0.25 * changes[3]


def test_offset_the_sensors_do_not_see_changes_the_image(phantom):
    q, o = _pose(phantom)
    w = _wrench(_mid(phantom))
    base = phantom.render(q, w, o)
    slid = phantom.render(q, w, o + [0.0, 4.0])
    assert _change(base, slid) > 3.0 * _change(base, phantom.render(q, w, o + [0.0, 0.2]))
    assert _change(base, phantom.render(q, w, o + [8.0, 0.0])) > 2.0 * _change(base, slid)


def _fov_mean(img):
    geo = sector(*img.shape[:2])
    return float(img[..., 0][geo.mask.astype(bool)].mean())


def test_poor_contact_darkens_the_image_with_dropout(phantom):
    q, o = _pose(phantom)
    lo = phantom.subject.force_window_n[0]
    good = phantom.render(q, _wrench(_mid(phantom)), o)
    soft = phantom.render(q, _wrench(0.3 * lo), o)
    air = phantom.render(q, _wrench(0.0), o)
    assert _fov_mean(air) < 0.5 * _fov_mean(soft) < 0.5 * _fov_mean(good)
    # lifted columns: the darkest columns of the soft frame are far darker than any of the good one
    assert _column_means(soft).min() < 0.3 * _column_means(good).min()


def _column_means(img):
    """Mean of each central image column between 60 and 120 mm deep."""
    geo = sector(*img.shape[:2])
    deep = (geo.depth > 60) & (geo.depth < 120) & geo.mask.astype(bool)
    return np.array([img[..., 0][:, c][deep[:, c]].mean() for c in range(60, 164)])


def test_force_is_only_partly_visible(phantom):
    """Just below vs. just above the window's low end: labels differ, images barely do."""
    q, o = _pose(phantom)
    lo = phantom.subject.force_window_n[0]
    below, above = phantom.render(q, _wrench(lo - 0.5), o), phantom.render(q, _wrench(lo + 0.5), o)
    assert phantom.label(q, _wrench(lo - 0.5), o) == 0 and phantom.label(q, _wrench(lo + 0.5), o) == 1
    soft = phantom.render(q, _wrench(0.3 * lo), o)
    assert _change(below, above) < 0.25 * _change(above, soft)


def _sinus_row(img):
    """Row of the bright sinus: the intensity-weighted centre of the central columns."""
    geo = sector(*img.shape[:2])
    mid = img.shape[1] // 2
    band = img[:, mid - 24:mid + 24].mean(axis=1) * (geo.depth[:, mid] > 40)
    rows = np.arange(img.shape[0])
    return float((rows * band**4).sum() / (band**4).sum())


def test_high_force_compresses_the_tissue_and_the_kidney_rises(phantom):
    lo, hi = phantom.subject.force_window_n
    assert phantom.indentation_mm(2 * hi) > phantom.indentation_mm(lo) > 0
    assert phantom.kidney_squash(lo) == 0.0 < phantom.kidney_squash(1.8 * hi)
    q, o = _pose(phantom)
    soft = _blur(phantom.render(q, _wrench(lo), o, size=(448, 448)))
    hard = _blur(phantom.render(q, _wrench(2.0 * hi), o, size=(448, 448)))
    assert _sinus_row(hard) < _sinus_row(soft) - 3


@pytest.mark.parametrize("size", [(15, 224), (224, 5000), (224.5, 224), ("a", 2), (224,)])
def test_bad_size_is_a_config_error(phantom, size):
    q, o = _pose(phantom)
    with pytest.raises(ConfigError, match="image size"):
        phantom.render(q, _wrench(5.0), o, size=size)


def test_bad_pose_is_a_value_error(phantom):
    with pytest.raises(ValueError, match="quat_wxyz must be finite and non-zero"):
        phantom.render([0, 0, 0, 0], _wrench(5.0))
    with pytest.raises(ValueError, match="wrench must be 6 finite numbers"):
        phantom.render([1, 0, 0, 0], [0, 0, np.nan, 0, 0, 0])
    with pytest.raises(ValueError, match="offset_mm must be 2 finite numbers"):
        phantom.render([1, 0, 0, 0], _wrench(5.0), offset_mm=(1.0, 2.0, 3.0))


def test_a_batch_shaped_single_pose_is_accepted(phantom):
    q, o = _pose(phantom)
    w = _wrench(_mid(phantom))
    assert np.array_equal(phantom.render(q[None], w[None], o[None]), phantom.render(q, w, o))


def test_a_capped_render_size_still_fills_the_requested_size():
    s = make_subject(1)
    ph = Phantom(s, max_render_px=160)
    q, o = _pose(ph)
    img = ph.render(q, _wrench(_mid(ph)), o, size=(480, 640))
    assert img.shape == (480, 640, 3)
    mask, dots = output_overlay(480, 640)
    outside = ~mask.astype(bool)
    outside[dots] = False  # the depth scale
    assert np.all(img[outside] == 0)  # the field of view stays crisp at the output size
    mask = mask.astype(bool)
    assert img[..., 0][mask].mean() > 40
    with pytest.raises(ConfigError, match="max_render_px"):
        Phantom(s, max_render_px=10)
