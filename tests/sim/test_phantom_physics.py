"""Issue 10's phantom: force decides at a fixed image, the window follows the visible body,
and the sonographer acts on what she perceives, never on the ground truth."""

import numpy as np
import pytest

from usdemo.sim import Phantom, demonstrate, make_subject, make_subjects
from usdemo.sim import quality as quality_module
from usdemo.sim.quality import SENSOR_TO_TIP_M, QUALITY_THRESHOLD, quality_terms
from usdemo.sim.subject import compression_ratio, force_for_compression


def _best(s):
    return np.asarray(s.best_quat_wxyz), np.asarray(s.best_offset_mm)


def _wrench(fz, fx=0.0):
    # the torque a lateral force Fx at the face reads at the sensor: the face moment stays 0
    return np.array([fx, 0.0, fz, 0.0, SENSOR_TO_TIP_M * fx, 0.0])


def test_label_flips_with_force_alone_at_a_fixed_image():
    s = make_subject(3)
    ph = Phantom(s, seed=1, max_render_px=64)
    q, o = _best(s)
    mid = force_for_compression(s, np.mean(s.compression_window))
    # Shear within and beyond static friction: the very same pixels, opposite labels.
    calm, pushed = _wrench(mid), _wrench(mid, fx=1.5 * s.friction * mid)
    a = ph.render(q, calm, o, size=(64, 64), frame_index=3)
    b = ph.render(q, pushed, o, size=(64, 64), frame_index=3)
    assert np.array_equal(a, b)
    assert ph.label(q, calm, o) == 1 and ph.label(q, pushed, o) == 0
    # Excess pressure: what the image alone shows of q* (view, coupling) is unchanged.
    hard = _wrench(force_for_compression(s, 1.3 * s.compression_window[1]))
    t_mid, t_hard = quality_terms(s, q, calm, o), quality_terms(s, q, hard, o)
    assert t_mid.image[0] == pytest.approx(t_hard.image[0], abs=1e-6) and t_hard.image[0] >= QUALITY_THRESHOLD
    assert ph.label(q, hard, o) == 0 and bool(t_hard.force_only_bad[0])


def test_coupling_shadow_follows_contact_physics_not_the_label_window():
    thin, thick = make_subject(6), make_subject(11)  # an elderly and an obese subject: windows 2-6 N and 7-22 N
    assert thin.force_window_n[1] < thick.force_window_n[0]
    fz = 0.5 * (thin.force_window_n[1] + thick.force_window_n[0])
    w = _wrench(fz)
    for s in (thin, thick):
        assert Phantom(s, seed=0, max_render_px=64).contact_gain(fz, w) is None  # fully coupled at the same force
    assert Phantom(thick, seed=0, max_render_px=64).contact_gain(0.3, _wrench(0.3)) is not None


def _oracle_features(n_per_subject=150):
    from scipy.spatial.transform import Rotation

    rows, labels, groups = [], [], []
    for s in make_subjects(24):
        rng = np.random.default_rng(s.index)
        err = rng.normal(0.0, 1.0, (n_per_subject, 3)) * np.radians(s.tolerance_deg) * 0.8
        quat = np.roll((s.best_rotation * Rotation.from_rotvec(err)).as_quat(), 1, axis=1)
        fz = rng.uniform(1.5, 25.0, n_per_subject)
        wrench = np.column_stack([np.zeros((n_per_subject, 2)), fz, np.zeros((n_per_subject, 3))])
        terms = quality_terms(s, quat, wrench, s.best_offset_mm)
        visible = s.soft_layers_mm * (1.0 - compression_ratio(s, fz))  # the layers as the image shows them
        rows.append(np.column_stack([terms.view, fz, visible, np.full(n_per_subject, s.fat_echo)]))
        labels.append(terms.total >= QUALITY_THRESHOLD)
        groups.append(np.full(n_per_subject, s.index))
    return np.vstack(rows), np.concatenate(labels), np.concatenate(groups)


def test_the_window_depends_on_what_the_image_shows():
    """Leave-subjects-out on oracle features: force matters beyond the view and what the
    image shows of the body, and transfers between subjects better together with the
    visible layer thickness (and the fat echo, the stiffness cue) than on its own."""
    from sklearn.tree import DecisionTreeClassifier
    from sklearn.metrics import balanced_accuracy_score
    from sklearn.model_selection import GroupKFold

    x, y, g = _oracle_features()

    def score(cols):
        pred = np.zeros(len(y), bool)
        for train, test in GroupKFold(4).split(x, y, g):
            model = DecisionTreeClassifier(max_depth=8, min_samples_leaf=10, class_weight="balanced",
                                           random_state=0).fit(x[train][:, cols], y[train])
            pred[test] = model.predict(x[test][:, cols])
        return balanced_accuracy_score(y, pred)

    view, force, visible, both = score([0]), score([0, 1]), score([0, 2, 3]), score([0, 1, 2, 3])
    assert both - visible > 0.10  # force decides what the image cannot
    assert both - force > 0.015  # and it transfers better read against the visible body
    assert both > 0.88 and force > view


class _Sealed:
    """A subject whose ground truth cannot be read: only its body."""

    SECRET = {"best_quat_wxyz", "best_rotation", "best_offset_mm", "tolerance_deg", "offset_tolerance_mm",
              "force_window_n", "max_shear_n", "compression_window", "friction"}

    def __init__(self, subject):
        self._subject = subject

    def __getattr__(self, name):
        if name in _Sealed.SECRET:
            raise AssertionError(f"the sonographer read the ground truth: subject.{name}")
        return getattr(self._subject, name)


def test_the_sonographer_never_reads_the_ground_truth(monkeypatch):
    def oracle(*args, **kwargs):
        raise AssertionError("the sonographer asked the oracle for q*")

    for name in ("quality", "quality_terms", "label"):
        monkeypatch.setattr(quality_module, name, oracle)
        monkeypatch.setattr(f"usdemo.sim.phantom.{name}", oracle)
    s = make_subject(5)
    sealed = demonstrate(_Sealed(s), 12.0, seed=2)
    monkeypatch.undo()
    plain = demonstrate(s, 12.0, seed=2)
    t = np.linspace(0.0, 12.0, 301)
    assert np.array_equal(sealed.state_at(t).wrench, plain.state_at(t).wrench)
