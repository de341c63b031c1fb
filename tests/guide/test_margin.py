"""The accept rule's margin: a flat model stays, a model with a clear gain moves, masks are shared, seeds repeat."""

import numpy as np
import pytest
import torch
from torch import nn

from usdemo.errors import ConfigError
from usdemo.guide import Bound, FullForwardScorer, FunctionScorer, Guide, ModelScorer, ProbeState, make_sampler
from usdemo.guide.margin import DEFAULT_CONFIDENCE, DEFAULT_MIN_GAIN, DEFAULT_PASSES, STAY, MarginRule, margin_of
from usdemo.model.network import EMBED_DIM, build_model

CURRENT = ProbeState.of([0.9, 0.1, -0.2, 0.3], [0.3, -0.2, 5.0, 0.01, -0.02, 0.0])
FZ = 4 + 2  # net4's branch input: the normalised pose (4), then the wrench (Fx, Fy, Fz, ...)


def _images(k=3):
    rng = np.random.default_rng(0)
    return [rng.integers(0, 256, (40, 40, 3), dtype=np.uint8) for _ in range(k)]


def _model(variant="net4", objective="paper"):
    torch.manual_seed(0)
    return build_model(variant, "small", image_size=32, objective=objective).eval()


def _flat(model, scale=0.0):
    """The head's weights on the pose/force branch scaled by ``scale`` (0: Q does not depend on the candidates)."""
    with torch.no_grad():
        model.head[0].weight[:, EMBED_DIM:] *= scale
    return model


def _rising_with_force(per_newton=1.0):
    """A net4 whose Q rises with the contact force Fz, the same through each of the head's 128 units:
    logit = per_newton * (mean over units of Fz) - 6, so Q(5 N) = 0.27 and Q(8 N) = 0.88."""
    model = _model()
    branch = nn.Linear(model.pose_force_mlp[0].in_features, EMBED_DIM)
    with torch.no_grad():
        branch.weight.zero_()
        branch.weight[:, FZ] = 1.0
        branch.bias.zero_()
        model.pose_force_mlp = nn.Sequential(branch, nn.ReLU())
        head_in, head_out = model.head[0], model.head[3]
        head_in.weight.zero_()
        head_in.weight[:, EMBED_DIM:] = torch.eye(EMBED_DIM)
        head_in.bias.zero_()
        head_out.weight.zero_()
        head_out.weight[1] = per_newton / EMBED_DIM
        head_out.bias[:] = torch.tensor([0.0, -6.0 * per_newton])
    return model.eval()


def _guide(model, sampler="cem", n=200, seed=0, margin=None):
    return Guide(ModelScorer(model, 32), make_sampler(sampler), Bound(), n=n, seed=seed, margin=margin)


@pytest.mark.parametrize("sampler", ["cem", "uniform"])
def test_a_model_whose_q_ignores_the_candidates_stays_in_every_decision(sampler):
    guide = _guide(_flat(_model()), sampler)
    for image in _images():
        for wrench in ([0, 0, 5.0, 0, 0, 0], [1.0, -0.5, 2.0, 0.02, 0.0, 0.0]):
            d = guide.decide(image, CURRENT.quat_wxyz, wrench)
            assert not d.accepted and d.advice == STAY
            assert d.margin.gain_mean == 0.0 and d.margin.gain_low == 0.0
            assert "within the model's spread" in d.why
            assert d.proposed == d.current


def test_the_margin_turns_a_nearly_flat_cloud_into_stay_where_the_plain_rule_would_move():
    guide = _guide(_flat(_model(), 1e-3))
    for image in _images():
        d = guide.decide(image, CURRENT.quat_wxyz, CURRENT.wrench)
        assert d.q_best > d.current.q  # the best of 200 always edges out where the probe is ...
        assert not d.accepted and d.advice == STAY  # ... by less than is worth a move
        assert d.margin.gain_mean < DEFAULT_MIN_GAIN
        # the paired gain's spread shrinks with the gain: the dropout samples agree on a tiny gain,
        # and it is the minimum that says it is not worth a move
        assert "below the minimum gain" in d.why and "e-0" in d.why


def test_a_model_with_a_clear_gain_moves():
    guide = _guide(_rising_with_force())
    d = guide.decide(_images(1)[0], CURRENT.quat_wxyz, CURRENT.wrench)
    assert d.accepted and d.proposed.wrench[2] > CURRENT.wrench[2] + 2.0
    m = d.margin
    assert m.passes == DEFAULT_PASSES and m.gain_low > 0.3 and m.gain_mean >= m.gain_low and m.p_gain == 1.0
    assert m.gain_mean == pytest.approx(d.proposed.q - d.current.q, abs=0.1)  # the dropout average near the eval gain
    j = d.to_dict()
    assert j["accepted"] and j["margin"]["move"] and j["margin"]["passes"] == DEFAULT_PASSES
    assert j["advice"].endswith(f"Fz {CURRENT.wrench[2]:.1f} -> {d.proposed.wrench[2]:.1f} N")
    assert j["why"].startswith("gain +") and "dropout passes" in j["why"]


def test_a_sure_gain_below_the_minimum_stays():
    """A gain in every dropout sample, but of Q 0.006 (a 100x gentler slope): below a minimum of 0.05 it stays."""
    guide = _guide(_rising_with_force(0.01), margin=MarginRule(min_gain=0.05))
    d = guide.decide(_images(1)[0], CURRENT.quat_wxyz, CURRENT.wrench)
    assert d.margin.gain_low > 0 and d.margin.p_gain == 1.0
    assert not d.accepted and "below the minimum gain 0.05" in d.why


@pytest.mark.parametrize("objective", ["paper", "move"])
def test_shared_masks_make_the_gain_of_a_state_over_itself_exactly_zero(objective):
    scorer = ModelScorer(_model("net3", objective), 32)
    scorer.begin(_images(1)[0])
    scorer.set_state(CURRENT)
    other = ProbeState.of([0.95, 0.0, -0.1, 0.3], [0.0, 0.0, 7.0, 0.0, 0.0, 0.0])
    quats = np.stack([CURRENT.quat_wxyz, CURRENT.quat_wxyz, other.quat_wxyz])
    wrenches = np.stack([CURRENT.wrench, CURRENT.wrench, other.wrench])
    q = scorer.dropout_q(quats, wrenches, 32, seed=0)
    assert q.shape == (32, 3)
    assert np.array_equal(q[:, 0], q[:, 1])  # the same state under the same mask: exactly equal, every pass
    assert np.std(q[:, 0]) > 0  # and the masks do differ from pass to pass
    evals = scorer.evaluations
    assert np.array_equal(q, scorer.dropout_q(quats, wrenches, 32, seed=0))  # a seed gives its masks back
    assert not np.array_equal(q, scorer.dropout_q(quats, wrenches, 32, seed=1))
    assert scorer.evaluations == evals  # the margin's passes are not candidate evaluations
    # the eval-mode scores are untouched by the passes (the hooks are gone, dropout is off)
    assert scorer.model.training is False
    assert np.array_equal(scorer.score(quats, wrenches), scorer.score(quats, wrenches))


def test_the_dropout_samples_average_to_the_eval_mode_q_for_a_linear_head():
    """Inverted dropout keeps the expectation: for the linear last layer, the mean logit over many masks
    approaches the eval-mode logit (a check that masks are scaled by 1 / keep)."""
    model = _rising_with_force()
    scorer = ModelScorer(model, 32)
    scorer.begin(_images(1)[0])
    scorer.set_state(CURRENT)
    q = scorer.dropout_q(CURRENT.quat_wxyz[None], CURRENT.wrench[None], 4000, seed=0)[:, 0]
    logit = np.log(q / (1 - q))
    q_eval = scorer.score(CURRENT.quat_wxyz[None], CURRENT.wrench[None])[0]
    assert logit.mean() == pytest.approx(np.log(q_eval / (1 - q_eval)), abs=0.02)


def test_decisions_repeat_under_a_seed_and_do_not_depend_on_what_came_before():
    image = _images(1)[0]
    a = _guide(_rising_with_force(0.3), seed=4).decide(image, CURRENT.quat_wxyz, CURRENT.wrench,
                                                       rng=np.random.default_rng(4))
    guide = _guide(_rising_with_force(0.3), seed=4)
    guide.decide(_images(2)[1], CURRENT.quat_wxyz, [0, 0, 3.0, 0, 0, 0])  # another decision first
    b = guide.decide(image, CURRENT.quat_wxyz, CURRENT.wrench, rng=np.random.default_rng(4))
    assert a.margin == b.margin and a.accepted == b.accepted
    assert a.to_dict()["margin"] == b.to_dict()["margin"]
    c = _guide(_rising_with_force(0.3), seed=5).decide(image, CURRENT.quat_wxyz, CURRENT.wrench,
                                                       rng=np.random.default_rng(4))
    assert c.margin != a.margin  # another seed, other masks


def test_the_full_forward_scorer_gives_the_same_margin():
    model = _rising_with_force(0.3)
    image = _images(1)[0]
    rule = MarginRule()
    fast, full = ModelScorer(model, 32), FullForwardScorer(model, 32)
    for s in (fast, full):
        s.begin(image)
        s.set_state(CURRENT)
    best = ([0.95, 0.0, -0.1, 0.3], [0.0, 0.0, 7.0, 0.0, 0.0, 0.0])
    a, b = rule.judge(fast, CURRENT, *best), rule.judge(full, CURRENT, *best)
    assert a.gain_mean == pytest.approx(b.gain_mean, abs=1e-6) and a.gain_low == pytest.approx(b.gain_low, abs=1e-6)


def test_scorers_without_dropout_keep_the_plain_rule_and_random_always_moves():
    oracle = FunctionScorer(lambda q, w, ctx: 1.0 / (1.0 + np.abs(w[:, 2] - 8.0)))
    d = Guide(oracle, make_sampler("cem"), Bound(), n=50).decide(None, CURRENT.quat_wxyz, CURRENT.wrench)
    assert d.margin is None and d.accepted and "beats the current" in d.why
    at_peak = Guide(FunctionScorer(lambda q, w, ctx: np.zeros(len(q))), make_sampler("cem"), Bound(), n=50)
    d = at_peak.decide(None, CURRENT.quat_wxyz, CURRENT.wrench)
    assert not d.accepted and d.advice == STAY and d.to_dict()["margin"] is None
    no_dropout = build_model("net4", "small", dropout=0.0, image_size=32)
    assert ModelScorer(no_dropout, 32).dropout_q(CURRENT.quat_wxyz[None], CURRENT.wrench[None], 8, 0) is None
    d = _guide(_flat(_model()), "random", n=1).decide(_images(1)[0], CURRENT.quat_wxyz, CURRENT.wrench)
    assert d.accepted and d.margin is None and "random move" in d.why


def test_margin_statistics_and_bad_parameters():
    m = margin_of(np.linspace(-0.1, 0.9, 11), confidence=0.9, min_gain=0.01)
    assert m.gain_mean == pytest.approx(0.4) and m.gain_low == pytest.approx(0.0) and not m.move  # 10 % quantile at 0
    assert m.p_gain == pytest.approx(9 / 11)
    assert margin_of(np.linspace(0.1, 0.9, 11)).move
    with pytest.raises(ConfigError, match="at least 2 dropout passes"):
        MarginRule(passes=1)
    with pytest.raises(ConfigError, match="confidence"):
        MarginRule(confidence=1.0)
    with pytest.raises(ConfigError, match="minimum gain"):
        MarginRule(min_gain=-0.1)


def test_the_command_lines_defaults_are_the_margins():
    from usdemo.commands import guide as command

    assert (command.MARGIN_PASSES, command.MARGIN_CONFIDENCE, command.MIN_GAIN) == (
        DEFAULT_PASSES, DEFAULT_CONFIDENCE, DEFAULT_MIN_GAIN)
