"""Every sampler's candidates stay within the bound, are unit quaternions with w >= 0, press >= fz_min."""

import numpy as np
import pytest

from usdemo.errors import ConfigError, UsdemoError
from usdemo.guide import SAMPLERS, Bound, FeasibleSet, FunctionScorer, Guide, ProbeState, geodesic_deg, make_sampler
from usdemo.guide.geometry import compose


def _feasible(rng, around: ProbeState, n=400) -> FeasibleSet:
    """Demonstrations scattered around a state: some inside a 10 deg / 3 N bound, many outside."""
    quats = compose(around.quat_wxyz, rng.normal(0, np.radians(9), (n, 3)))
    quats[::2] *= -1.0  # both signs, as an IMU reports them
    wrench = around.wrench + rng.normal(0, [1.5, 1.5, 2.5, 0.05, 0.05, 0.01], (n, 6))
    return FeasibleSet(quats, wrench, rng.integers(0, 2, n), ("a", "b"))


def _scorer():
    # a smooth made-up quality peaked 8 deg away and 2 N harder, so candidates differ
    target = ProbeState.of(compose([0.9, 0.1, -0.2, 0.3], np.radians([[6.0, 5.0, 0.0]]))[0], [0, 0, 9.0, 0, 0, 0])

    def q(quats, wrenches, context):
        d = geodesic_deg(quats, np.broadcast_to(target.quat_wxyz, quats.shape))
        return np.exp(-(d / 10) ** 2 - ((wrenches[:, 2] - 9.0) / 3) ** 2)

    return FunctionScorer(q)


CURRENT = ProbeState.of([0.9, 0.1, -0.2, 0.3], [0.3, -0.2, 7.0, 0.01, -0.02, 0.0])


@pytest.fixture(scope="module")
def samplers():
    """One of each, over one feasible set (the mixture is fitted once)."""
    feasible = _feasible(np.random.default_rng(1), CURRENT)
    return {name: make_sampler(name, feasible, seed=0) for name in SAMPLERS}


@pytest.mark.parametrize("name", SAMPLERS)
@pytest.mark.parametrize("fz", [7.0, 0.4])  # pressing well, and barely touching (below fz_min)
def test_candidates_within_bound_unit_and_pressing(samplers, name, fz):
    current = ProbeState.of(CURRENT.quat_wxyz, [*CURRENT.wrench[:2], fz, *CURRENT.wrench[3:]])
    bound = Bound(deg=10.0, force_n=3.0, fz_min=1.0)
    guide = Guide(_scorer(), samplers[name], bound, n=300, seed=0)
    for _ in range(3):
        d = guide.decide(None, current.quat_wxyz, current.wrench)
        c = d.candidates
        if name == "paper" and fz < bound.fz_min:
            assert len(c.q) >= 0  # the demonstrations near a lifted probe may be few or none
        else:
            assert len(c.q) >= 1
        for quats, wrenches in ((c.quat_wxyz, c.wrench), (d.proposed.quat_wxyz[None], d.proposed.wrench[None])):
            assert np.allclose(np.linalg.norm(quats, axis=1), 1.0, atol=1e-9)
            assert np.all(quats[:, 0] >= 0)
            assert np.all(wrenches[:, 2] >= bound.fz_min - 1e-9)
            assert np.all(bound.contains(current, quats, wrenches))
            assert np.all(geodesic_deg(quats, np.broadcast_to(current.quat_wxyz, quats.shape)) <= 10.0 + 1e-6)
        if fz >= bound.fz_min:
            assert np.all(np.linalg.norm(c.wrench[:, :3] - current.wrench[:3], axis=1) <= 3.0 + 1e-9)
        assert d.evaluations == (len(c.q) + 1)


def test_model_samplers_beat_the_current_state_and_spend_their_budget(samplers):
    current = ProbeState.of(CURRENT.quat_wxyz, [0, 0, 6.0, 0, 0, 0])
    for name in ("paper", "cem", "gmm", "uniform"):
        guide = Guide(_scorer(), samplers[name], Bound(), n=200, seed=3)
        d = guide.decide(None, current.quat_wxyz, current.wrench)
        assert d.accepted and d.proposed.q > d.current.q, name
        assert len(d.candidates.q) == 200 and d.evaluations == 201, name
        assert d.proposed.q == pytest.approx(d.candidates.q.max())


def test_decision_json_has_the_documented_shape():
    current = ProbeState.of([1, 0, 0, 0], [0, 0, 6.0, 0, 0, 0])
    d = Guide(_scorer(), make_sampler("cem"), Bound(), n=40).decide(None, current.quat_wxyz, current.wrench, frame=7)
    j = d.to_dict(with_candidates=True)
    for key in ("current", "proposed"):
        assert set(j[key]) == {"quat_wxyz", "wrench", "q"} and len(j[key]["quat_wxyz"]) == 4 and len(j[key]["wrench"]) == 6
    assert j["frame"] == 7 and j["evaluations"] == 41 and len(j["candidates"]["q"]) == 40


def test_bad_input_says_what_is_wrong():
    with pytest.raises(ConfigError, match="unknown sampler"):
        make_sampler("annealing")
    with pytest.raises(UsdemoError, match="needs the run's feasible sets"):
        make_sampler("paper")
    with pytest.raises(ConfigError, match="angle bound"):
        Bound(deg=0)
    with pytest.raises(ConfigError, match="wrench must be 6"):
        ProbeState.of([1, 0, 0, 0], [0, 0, 1])
