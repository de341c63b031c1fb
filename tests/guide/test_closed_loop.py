"""Closed loop on the phantom: the q* oracle fixes a known bad start; guide-eval repeats itself for a seed."""

import numpy as np
import pytest

from usdemo.errors import ConfigError
from usdemo.guide import Bound, FunctionScorer, Guide, make_sampler
from usdemo.guide.closed_loop import EvalConfig, _held_out_check, guide_eval, parse_sampler_spec
from usdemo.guide.phantom_env import PhantomEnv
from usdemo.jobs import run_to_end


@pytest.fixture(scope="module")
def env():
    return PhantomEnv(5, seed=0, frame_size=(48, 64), demo_seconds=30.0)


def _oracle(env):
    return FunctionScorer(lambda q, w, ctx: env.quality(q, w, ctx.offset_mm), "q*")


@pytest.mark.parametrize("kind", ["pose", "force"])
def test_the_oracle_improves_q_star_on_a_known_bad_start(env, kind):
    start = env.start(kind, np.random.default_rng([7, 3]))  # a slide that leaves q* >= 0.5 reachable
    assert env.q_star(start) < 0.5
    guide = Guide(_oracle(env), make_sampler("cem"), Bound(10.0, 3.0), n=200, seed=0)
    state, trace = start, [env.q_star(start)]
    for _ in range(6):
        d = guide.decide(None, state.quat_wxyz, state.wrench, context=state)
        state = env.execute(state, d.proposed.quat_wxyz, d.proposed.wrench, np.random.default_rng(0), noise=False)
        trace.append(env.q_star(state))
        if trace[-1] >= 0.5:
            break
    assert all(b >= a - 1e-9 for a, b in zip(trace, trace[1:])), trace  # the accept rule never makes it worse
    assert trace[-1] >= 0.5, trace


def _strip(result):
    """The result without wall-clock times (the only part a seed does not fix)."""
    out = {k: v for k, v in result.items() if k not in ("seconds", "records")}
    out["methods"] = [{k: v for k, v in m.items() if k != "timing"} for m in result["methods"]]
    out["records"] = {k: [{f: v for f, v in r.items() if f != "seconds"} for r in rs] for k, rs in result["records"].items()}
    return out


def _cfg(tiny_run, **changes):
    base = dict(checkpoint=str(tiny_run / "best.pt"), subjects=(5,), starts=3, steps=2, samplers=("cem:30", "paper:30"),
                n=30, seed=4, frame_size=(48, 64), reach_n=80, demo_seconds=30.0)
    return EvalConfig(**{**base, **changes})


def test_guide_eval_is_deterministic_for_a_seed(tiny_run):
    cfg = _cfg(tiny_run)
    events = []
    first = run_to_end(guide_eval(cfg), events.append)
    second = run_to_end(guide_eval(cfg))
    assert _strip(first) == _strip(second)
    assert [e.kind for e in events][-1] == "done" and sum(e.kind == "step" for e in events) == 3
    labels = [m["method"] for m in first["methods"]]
    assert labels == ["cem:30", "paper:30", "random-accept", "oracle-cem:30", "oracle-paper:30", "random", "stay"]
    cem = first["methods"][0]
    assert cem["counts"]["starts"] == 3 and cem["evaluations_per_decision"] == 31
    assert set(cem["per_kind"]) == {"pose", "force", "both"} and "spearman_q_qstar" in cem
    assert [s["kind"] for s in first["starts_detail"]] == ["pose", "force", "both"]
    assert first["margin"] == {"passes": 32, "confidence": 0.9, "min_gain": 0.01, "seed": cfg.seed}
    assert all(len(cem["reachable"]["ci95"] or [0, 1]) == 2 for cem in first["methods"])
    other = run_to_end(guide_eval(cfg.__class__(**{**cfg.__dict__, "seed": 5})))
    assert [s["q_start"] for s in other["starts_detail"]] != [s["q_start"] for s in first["starts_detail"]]


def test_reachability_is_decided_without_the_methods(tiny_run):
    """The same starts with other methods (or none but the floors) give the same reachable set."""
    one = run_to_end(guide_eval(_cfg(tiny_run, samplers=("cem:30", "paper:30"))))
    other = run_to_end(guide_eval(_cfg(tiny_run, samplers=("random",))))
    keys = ("start", "subject", "kind", "q_start", "best_q", "reachable")
    assert [{k: s[k] for k in keys} for s in one["starts_detail"]] == [{k: s[k] for k in keys} for s in other["starts_detail"]]
    assert all(0.0 <= s["best_q"] <= 1.0 for s in one["starts_detail"])


def test_reachability_search_finds_what_the_oracle_reaches(env):
    """No oracle run ends above the best q* the reachability search found for its start."""
    from usdemo.guide.closed_loop import reachability

    bound = Bound(10.0, 3.0)
    for j, kind in enumerate(["pose", "force", "both"]):
        start = env.start(kind, np.random.default_rng([3, j]))
        reach = reachability(env, start, bound, 4, 1500, (3, j))
        guide = Guide(_oracle(env), make_sampler("cem"), bound, n=200, seed=0)
        state = start
        for _ in range(4):
            d = guide.decide(None, state.quat_wxyz, state.wrench, context=state)
            state = env.execute(state, d.proposed.quat_wxyz, d.proposed.wrench, np.random.default_rng(0), noise=False)
        assert env.q_star(state) <= reach["best_q"] + 0.02, (kind, env.q_star(state), reach)


def test_success_needs_the_good_state_held():
    from usdemo.guide.closed_loop import success_rule

    assert success_rule([0.2, 0.6, 0.4]) == {"success": False, "first_good": 1, "final_q": 0.4}
    assert success_rule([0.2, 0.4, 0.6]) == {"success": False, "first_good": 2, "final_q": 0.6}
    assert success_rule([0.2, 0.6, 0.3, 0.55, 0.7]) == {"success": True, "first_good": 1, "final_q": 0.7}
    assert success_rule([0.2, 0.3, 0.4])["first_good"] is None


def test_random_accept_floor_uses_the_samplers_accept_rule(tiny_run):
    """random-accept draws one uniform candidate and keeps it only when the model's Q is higher."""
    from usdemo.guide.closed_loop import _methods
    from usdemo.guide.decision import Guide as G
    from usdemo.model.checkpoint import load_model

    model, ckpt = load_model(str(tiny_run / "best.pt"))
    methods = {m.label: m for m in _methods(_cfg(tiny_run, samplers=("cem:30",)), [("net4", model, ckpt)], None)}
    floor, cem = methods["random-accept"], methods["cem:30"]
    assert floor.scorer == "model" and floor.n == 1 and floor.guide.sampler.uses_model and cem.guide.sampler.uses_model
    assert not methods["random"].guide.sampler.uses_model  # the unconditional floor always moves
    assert floor.guide.margin == cem.guide.margin  # and the same margin on the model's gain
    # the same rule as the samplers': a scorer that likes where the probe is keeps it there
    here = np.array([1.0, 0.0, 0.0, 0.0])
    keeps = FunctionScorer(lambda q, w, ctx: -np.linalg.norm(np.asarray(q) - here, axis=1), "prefers-here")
    for name in ("uniform", "cem"):
        g = G(keeps, make_sampler(name), Bound(10.0, 3.0), n=1 if name == "uniform" else 30, seed=0)
        d = g.decide(None, here, np.array([0, 0, 5.0, 0, 0, 0]))
        assert not d.accepted and np.allclose(d.proposed.quat_wxyz, here)
    likes = FunctionScorer(lambda q, w, ctx: np.linalg.norm(np.asarray(q) - here, axis=1), "prefers-away")
    d = G(likes, make_sampler("uniform"), Bound(10.0, 3.0), n=1, seed=0).decide(None, here, np.array([0, 0, 5.0, 0, 0, 0]))
    assert d.accepted


def test_mcnemar_and_wilson_are_the_textbook_ones():
    from statsmodels.stats.contingency_tables import mcnemar as sm_mcnemar

    from usdemo.guide.closed_loop import mcnemar, wilson

    a = [True] * 30 + [False] * 10 + [True] * 3 + [False] * 57
    b = [True] * 30 + [True] * 10 + [False] * 3 + [False] * 57
    ours = mcnemar(a, b)
    table = [[30, 3], [10, 57]]
    assert ours["only_first"] == 3 and ours["only_second"] == 10
    assert ours["p"] == pytest.approx(sm_mcnemar(table, exact=True).pvalue)
    lo, hi = wilson(52, 100)
    assert (lo, hi) == pytest.approx((0.4231, 0.6153), abs=1e-4)


def test_held_out_subjects_only(env):
    ckpt = {"split": {"train_subjects": ["SIM-01", "SIM-05"], "val_subjects": ["SIM-02"]}}
    with pytest.raises(ConfigError, match="SIM-05 took part in training"):
        _held_out_check(ckpt, None, {5: env})
    _held_out_check({"split": {"train_subjects": ["SIM-01"], "val_subjects": []}}, None, {5: env})


def test_sampler_specs():
    assert parse_sampler_spec("cem:200", 1000) == ("cem", 200)
    assert parse_sampler_spec("paper", 1000) == ("paper", 1000)
    with pytest.raises(ConfigError, match="whole number"):
        parse_sampler_spec("cem:lots", 1000)


def test_good_views_are_good_and_a_method_that_holds_still_keeps_them(env, tiny_run):
    start = env.good_start(np.random.default_rng([3, 1]))
    assert env.q_star(start) >= 0.5 and start.kind == "good"
    result = run_to_end(guide_eval(_cfg(tiny_run, starts=1, good_starts=4)))
    good = result["good_views"]
    assert len(good["starts"]) == 4 and all(s["q_start"] >= 0.5 for s in good["starts"])
    rows = {r["method"]: r for r in good["summary"]}
    assert set(rows) == {m["method"] for m in result["methods"]}
    assert rows["stay"]["stay"]["rate"] == 1.0 and rows["stay"]["stay"]["n"] == 4
    assert rows["random"]["stay"]["rate"] == 0.0  # one uniform move, always taken
    # the oracle moves only for a better q*: wherever it moved, q* was higher without the hand's noise; the rates
    # carry their intervals
    assert all(r["stay"]["ci95"] is not None and 0.0 <= r["still_good"]["rate"] <= 1.0 for r in rows.values())
