"""The pose/force branch trains: its sensitivity grows from zero, resume keeps its own rate, flat models are refused.

The sensitivity (usdemo.model.sensitivity) is the mean |change of the logit| when only
(P, F) moves within the guidance bound. On a study whose images carry no information and
whose label depends on pose and force alone, a branch that trains must make it grow; the
old scheme (zero pose/force columns in the warm-started head, one learning rate) left it at
zero, which is what made guidance's candidate clouds flat.
"""

import math
import shutil

import numpy as np
import pytest
import torch

from usdemo.errors import ConfigError
from usdemo.model import TrainConfig, build_model, fit, load_checkpoint, load_model, resume_config, run_to_end
from usdemo.model.sensitivity import (FLAT_RATIO, MOVE_DEG, MOVE_FORCE_N, MOVE_FZ_MIN_N, MOVE_LEVER_M,
                                      moves_within_bound, pose_force_sensitivity)
from usdemo.model.train import _warm_start, make_optimizer

from fakes import write_study

OLD_SCHEME = {"branch_lr_scale": 1.0, "branch_init": 0.0}


@pytest.fixture(scope="module")
def blind_study(tmp_path_factory):
    """Three subjects, 150 frames each; good and bad differ only in tilt and Fz."""
    folder = tmp_path_factory.mktemp("blind")
    write_study(folder, n_frames=150, blind=True)
    return folder


def _blind_config(study, out, epochs, **changes):
    # The CPU preset's rate (lr 0.01, the small backbone); no validation: best.pt is the last epoch
    return TrainConfig(data=[str(study)], out=str(out), backbone="small", image_size=32, lr=0.01, epochs=epochs,
                       warm_start_epochs=1, batch_size=16, split="none", tensorboard=False, **changes)


@pytest.mark.slow
def test_the_branch_learns_where_only_pose_and_force_tell(blind_study, tmp_path):
    new = run_to_end(fit(_blind_config(blind_study, tmp_path / "new", epochs=3)))
    old = run_to_end(fit(_blind_config(blind_study, tmp_path / "old", epochs=3, **OLD_SCHEME)))
    assert new.sensitivity["on"] == "training frames" and old.sensitivity["frames"] == new.sensitivity["frames"]
    # the old scheme: the logit moves by hundredths when (P, F) moves by the whole bound
    assert old.sensitivity["sensitivity"] < 0.1
    # the new one: by more than a logit, and by more than a third of its spread across frames (the target)
    assert new.sensitivity["sensitivity"] > 1.0
    assert new.sensitivity["sensitivity"] > 20 * old.sensitivity["sensitivity"]
    assert new.sensitivity["ratio"] > 1 / 3
    saved = load_checkpoint(new.best)["sensitivity"]
    assert saved["sensitivity"] == pytest.approx(new.sensitivity["sensitivity"])
    assert new.report["sensitivity"]["spread"] == pytest.approx(new.sensitivity["spread"])


def test_the_joint_start_is_almost_the_classifier_and_its_branch_is_not_zero():
    torch.manual_seed(0)
    classifier = build_model("image", "small", image_size=32).eval()
    joint = build_model("net4", "small", image_size=32).eval()
    width = classifier.head[0].weight.shape[1]
    _warm_start(joint, classifier.state_dict(), "test", branch_init=0.1)
    columns = joint.head[0].weight[:, width:]
    assert columns.abs().max() > 0 and columns.abs().max() <= 0.1 / math.sqrt(joint.head[0].weight.shape[1]) + 1e-7
    s, p, f = torch.rand(64, 3, 32, 32), torch.randn(64, 4), torch.randn(64, 6)
    with torch.no_grad():
        a, b = joint(s, p, f), classifier(s)
    log_odds = lambda x: x[:, 1] - x[:, 0]  # noqa: E731
    assert (log_odds(a) - log_odds(b)).abs().max() < 0.05


def test_the_branch_and_head_have_their_own_rate_and_resume_keeps_it(tiny_config, tmp_path):
    cfg = tiny_config.replace(epochs=2, warm_start_epochs=1, max_steps=2, branch_lr_scale=7.0)
    model = build_model("net4", "small", image_size=32)
    groups = make_optimizer(model, cfg).param_groups
    assert [g["name"] for g in groups] == ["encoder", "branch"] and [g["lr"] for g in groups] == [cfg.lr, 7 * cfg.lr]
    n_encoder = sum(1 for n, _ in model.named_parameters() if n.startswith("encoder."))
    assert len(groups[0]["params"]) == n_encoder and len(groups[1]["params"]) == len(list(model.parameters())) - n_encoder
    assert len(make_optimizer(build_model("image", "small", image_size=32), cfg).param_groups) == 1

    run_to_end(fit(cfg.replace(out=str(tmp_path / "straight"))))
    run_to_end(fit(cfg.replace(out=str(tmp_path / "split"), epochs=1)))
    run_to_end(fit(resume_config(tmp_path / "split" / "last.pt", epochs=2)))
    a, b = load_checkpoint(tmp_path / "straight" / "last.pt"), load_checkpoint(tmp_path / "split" / "last.pt")
    assert [g["lr"] for g in b["optimizer"]["param_groups"]] == [cfg.lr, 7 * cfg.lr]
    for k in a["model"]:
        assert torch.allclose(a["model"][k].float(), b["model"][k].float(), atol=1e-6, rtol=1e-5), k
    with pytest.raises(ConfigError, match="branch_lr_scale cannot change"):
        resume_config(tmp_path / "split" / "last.pt", branch_lr_scale=1.0)


def test_a_config_saved_before_the_branch_rate_reads_back_as_the_old_scheme():
    saved = TrainConfig(data=["x"]).to_dict()
    del saved["branch_lr_scale"], saved["branch_init"]
    cfg = TrainConfig.from_dict(saved)
    assert (cfg.branch_lr_scale, cfg.branch_init) == (1.0, 0.0)
    assert len(make_optimizer(build_model("net4", "small", image_size=32), cfg).param_groups) == 1


def test_moves_lie_within_the_guidance_bound():
    from usdemo.guide.geometry import Bound, ProbeState

    bound = Bound()
    assert (bound.deg, bound.force_n, bound.lever_m, bound.fz_min) == (MOVE_DEG, MOVE_FORCE_N, MOVE_LEVER_M, MOVE_FZ_MIN_N)
    rng = np.random.default_rng(0)
    quat = np.array([[np.cos(0.2), np.sin(0.2), 0.0, 0.0]])
    wrench = np.array([[0.1, -0.2, 5.0, 0.01, 0.0, -0.02]])
    q2, f2 = moves_within_bound(quat, wrench, 500, rng)
    assert bound.contains(ProbeState.of(quat[0], wrench[0]), q2, f2).all()
    # uniform in the ball: a good share of the moves reach past half the angle
    from usdemo.guide.geometry import geodesic_deg
    assert (geodesic_deg(quat[0], q2) > MOVE_DEG / 2).mean() > 0.6


def _flat(tiny_config, tmp_path):
    """A trained model made flat for real: its head ignores the pose/force features."""
    run = run_to_end(fit(tiny_config.replace(max_steps=2)))
    ckpt = load_checkpoint(run.best)
    model, _ = load_model(run.best)
    with torch.no_grad():
        model.head[0].weight[:, 128:] = 0.0
    images = torch.rand(20, 3, 32, 32)
    quats = np.tile([1.0, 0.0, 0.0, 0.0], (20, 1))
    wrenches = np.tile([0.0, 0.0, 5.0, 0.0, 0.0, 0.0], (20, 1))
    return ckpt, pose_force_sensitivity(model, images, quats, wrenches)


def test_the_guidance_check_refuses_a_flat_model(tiny_config, tmp_path):
    from usdemo.guide.scoring import check_model_for_guidance

    ckpt, figure = _flat(tiny_config, tmp_path)
    assert figure["sensitivity"] == 0.0 and figure["spread"] > 0
    assert check_model_for_guidance(ckpt, "run/best.pt") is None  # as trained: it has a figure, not flat
    with pytest.raises(ConfigError, match=r"barely depends on pose and force \(sensitivity 0 vs spread"):
        check_model_for_guidance({**ckpt, "sensitivity": figure}, "run/best.pt")
    assert check_model_for_guidance({**ckpt, "sensitivity": figure}, "run/best.pt", allow_flat=True) is None
    just_over = {**figure, "sensitivity": 1.01 * FLAT_RATIO * figure["spread"]}
    assert check_model_for_guidance({**ckpt, "sensitivity": just_over}, "run/best.pt") is None
    old = {k: v for k, v in ckpt.items() if k != "sensitivity"}
    assert "sensitivity is unknown" in check_model_for_guidance(old, "run/best.pt")


def test_evaluate_measures_the_sensitivity_of_any_checkpoint(tiny_config, study):
    """Where a checkpoint predates the figure, ``usdemo evaluate`` is where it comes from."""
    from usdemo.model import evaluate
    from usdemo.model.report import evaluation_summary

    run = run_to_end(fit(tiny_config.replace(max_steps=2)))
    report = run_to_end(evaluate(run.best, [str(study / "s3.h5")]))
    figure = report["sensitivity"]
    assert figure["on"] == "evaluated frames" and figure["frames"] == report["n"] and figure["spread"] > 0
    assert any(line.startswith("pose/force sensitivity: moving (P, F) within 10 deg")
               for line in evaluation_summary(report))


def test_the_runs_core_reads_the_sensitivity(tiny_config, tmp_path):
    from usdemo.model.runs import compare_runs, read_run

    run = run_to_end(fit(tiny_config.replace(max_steps=2)))
    summary = read_run(run.out)
    figure = summary.sensitivity()
    assert figure["sensitivity"] == pytest.approx(run.sensitivity["sensitivity"])
    assert figure["flat"] in (True, False) and figure["line"].startswith("pose/force sensitivity:")
    rows = {r[0]: r for r in compare_runs(summary, summary)}
    assert rows["sensitivity / spread"][3] == "+0.000" and rows["branch lr scale"][1] == "10.000"
    old = read_run(tmp_path / "nothing")  # a run folder from before the figure: unknown, not an error
    assert old.sensitivity()["flat"] is None and old.sensitivity()["line"] == "pose/force sensitivity: unknown"
