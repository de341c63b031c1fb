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
    out = {k: v for k, v in result.items() if k != "seconds"}
    out["methods"] = [{k: v for k, v in m.items() if k != "timing"} for m in result["methods"]]
    return out


def test_guide_eval_is_deterministic_for_a_seed(tiny_run):
    cfg = EvalConfig(checkpoint=str(tiny_run / "best.pt"), subjects=(5,), starts=3, steps=2,
                     samplers=("cem:30", "paper:30"), n=30, seed=4, frame_size=(48, 64), reach_n=60, reach_factor=2,
                     demo_seconds=30.0)
    events = []
    first = run_to_end(guide_eval(cfg), events.append)
    second = run_to_end(guide_eval(cfg))
    assert _strip(first) == _strip(second)
    assert [e.kind for e in events][-1] == "done" and sum(e.kind == "step" for e in events) == 3
    labels = [m["method"] for m in first["methods"]]
    assert labels == ["cem:30", "paper:30", "oracle-cem:30", "oracle-paper:30", "random", "stay"]
    cem = first["methods"][0]
    assert cem["counts"]["starts"] == 3 and cem["evaluations_per_decision"] == 31
    assert set(cem["per_kind"]) == {"pose", "force", "both"} and "spearman_q_qstar" in cem
    assert [s["kind"] for s in first["starts_detail"]] == ["pose", "force", "both"]
    other = run_to_end(guide_eval(cfg.__class__(**{**cfg.__dict__, "seed": 5})))
    assert [s["q_start"] for s in other["starts_detail"]] != [s["q_start"] for s in first["starts_detail"]]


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
