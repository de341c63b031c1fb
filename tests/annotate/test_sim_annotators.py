"""Simulated annotators: reliability as configured, human-like errors, written like a person."""

import numpy as np
import pytest

from usdemo.annotate import LabelStore, RecordingRef
from usdemo.errors import ConfigError
from usdemo.sim.annotators import DEFAULT_PROFILES, AnnotatorProfile, enter_like_a_person, judge, profiles_for, simulate_annotators


def _truth(n=20000, seed=0):
    rng = np.random.default_rng(seed)
    q = rng.random(n)
    return (q >= 0.5).astype(np.int8), q


def test_lapses_give_the_configured_sensitivity_and_specificity():
    truth, q = _truth()
    said = judge(AnnotatorProfile("x", sensitivity=0.9, specificity=0.7), truth, q, np.random.default_rng(1))
    assert abs(np.mean(said[truth == 1] == 1) - 0.9) < 0.015
    assert abs(np.mean(said[truth == 0] == 0) - 0.7) < 0.015


def test_perceptual_noise_puts_errors_near_the_threshold():
    truth, q = _truth()
    said = judge(AnnotatorProfile("x", threshold_noise=0.08), truth, q, np.random.default_rng(2))
    wrong = said != truth
    assert wrong[np.abs(q - 0.5) < 0.03].mean() > 0.3
    assert wrong[np.abs(q - 0.5) > 0.3].mean() < 0.001
    biased = judge(AnnotatorProfile("y", threshold=0.6), truth, q, np.random.default_rng(3))
    assert np.all(biased[(q >= 0.5) & (q < 0.6)] == 0) and np.all(biased[q >= 0.6] == 1)


def test_coverage_and_determinism():
    truth, q = _truth(1000)
    p = AnnotatorProfile("x", sensitivity=0.8, specificity=0.8, threshold_noise=0.05, coverage=0.6)
    a = judge(p, truth, q, np.random.default_rng(5))
    b = judge(p, truth, q, np.random.default_rng(5))
    assert np.array_equal(a, b)
    assert np.all(a[600:] == -1) and np.all(a[:600] >= 0)


def test_bad_profiles():
    with pytest.raises(ConfigError, match="sensitivity must be in"):
        AnnotatorProfile("x", sensitivity=1.5)
    with pytest.raises(ConfigError, match="--annotators must be >= 1"):
        profiles_for(0)
    names = [p.name for p in profiles_for(5, seed=3)]
    assert names[:3] == [p.name for p in DEFAULT_PROFILES] and len(set(names)) == 5


def test_entered_like_a_person_with_undos(store, ref):
    rng = np.random.default_rng(0)
    wanted = np.repeat(np.array([1, 0, 1, -1, 0], np.int8), 40)
    with store.open(ref, "x") as labels:
        enter_like_a_person(labels, wanted, undo_rate=0.5, rng=rng)
        assert np.array_equal(labels.labels, wanted)
        kinds = [o["kind"] for o in labels.ops]
    assert kinds.count("set") >= 4 and "undo" in kinds
    assert np.array_equal(store.read(ref, "x").labels, wanted)


def test_default_annotators_on_a_recording_are_ordered_by_reliability(recording):
    names = simulate_annotators(recording, seed=4)
    ref = RecordingRef.from_recording(recording)
    store = LabelStore.for_recording(recording)
    from usdemo.recording import Recording

    with Recording.open(recording) as rec:
        truth = rec.sim_truth()["video"]["label"]
    acc = []
    for name in names:
        lab = store.read(ref, name).labels
        done = lab >= 0
        acc.append(np.mean(lab[done] == truth[done]))
    assert acc[0] > 0.85 and acc[0] > acc[2]
    assert store.read(ref, "sim-novice").counts()["labelled"] == round(0.7 * ref.n_frames)


def test_on_a_phantom_recording(tmp_path):
    from usdemo.recording import Recording
    from usdemo.sim.record import SimulateConfig, simulate_recording

    path = tmp_path / "phantom.h5"
    for _ in simulate_recording(path, SimulateConfig(seconds=8.0, size=(32, 24), seed=3)):
        pass
    names = simulate_annotators(path, seed=0)
    ref = RecordingRef.from_recording(path)
    with Recording.open(path) as rec:
        truth = rec.sim_truth()["video"]["label"]
    _, matrix = LabelStore.for_recording(path).matrix(ref, names)
    acc = [np.mean(matrix[matrix[:, j] >= 0, j] == truth[matrix[:, j] >= 0]) for j in range(3)]
    assert acc[0] > 0.85 and acc[0] > acc[2]
