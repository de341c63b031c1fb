"""The objectives: paper (absolute), move and move-rank (the state now and a move within the bound).

Pairs never cross recordings (so never subjects) and lie within the guidance bound; the
paper objective is trained exactly as before the objectives existed; a move model's
objective travels through the checkpoint and the ONNX file; early stopping stops on a
plateau; the ranking loss orders two moves of one image.
"""

import csv
import json
import math

import numpy as np
import pytest
import torch
from scipy.spatial.transform import Rotation

from usdemo.errors import ConfigError
from usdemo.model import TrainConfig, collect_frames, fit, load_model, run_to_end
from usdemo.model import train as train_module
from usdemo.model.network import (MOVE_SCALE_FORCE_N, MOVE_SCALE_RAD, MOVE_SCALE_TORQUE_NM, build_model,
                                  relative_rotvec)
from usdemo.model.pairs import MoveDataset, PairBound, draw_partners, pair_table, rank_loss


def test_relative_rotation_is_scipys(rng=np.random.default_rng(3)):
    now = Rotation.random(64, random_state=4)
    v = rng.normal(size=(64, 3)) * 0.4
    v[0] = 0.0
    nxt = now * Rotation.from_rotvec(v)
    q_now, q_next = now.as_quat(scalar_first=True), nxt.as_quat(scalar_first=True)
    q_next[1::2] *= -1.0  # either sign of a quaternion is the same orientation
    got = relative_rotvec(torch.tensor(q_now), torch.tensor(q_next)).numpy()
    np.testing.assert_allclose(got, v, atol=1e-9)


def test_the_move_scales_are_the_guidance_bound():
    from usdemo.guide.geometry import Bound

    b = Bound()
    assert MOVE_SCALE_RAD == pytest.approx(b.rad)
    assert MOVE_SCALE_FORCE_N == b.force_n and MOVE_SCALE_TORQUE_NM == pytest.approx(b.torque_nm)
    p = PairBound()
    assert (p.deg, p.force_n, p.lever_m, p.fz_min) == (b.deg, b.force_n, b.lever_m, b.fz_min)


def test_pairs_stay_in_one_recording_and_within_the_bound(study):
    frames = collect_frames([str(study)])
    rows = np.arange(len(frames))
    table = pair_table(frames, rows)
    assert np.array_equal(table.anchors, rows) and table.counts.sum() == len(table.partners) > 0
    rot = Rotation.from_quat(frames.pose, scalar_first=True)
    for k, a in enumerate(table.anchors):
        partners = table.partners[table.indptr[k]:table.indptr[k + 1]]
        assert a not in partners
        assert np.all(frames.source[partners] == frames.source[a])
        assert np.all(frames.subject[partners] == frames.subject[a])
        angle = np.degrees((rot[int(a)].inv() * rot[partners]).magnitude())
        assert np.all(angle <= 10.0 + 1e-6)
        d = frames.wrench[partners] - frames.wrench[a]
        assert np.all(np.linalg.norm(d[:, :3], axis=1) <= 3.0 + 1e-6)
        assert np.all(np.linalg.norm(d[:, 3:6], axis=1) <= 0.18 + 1e-6)
        assert np.all(frames.wrench[partners, 2] >= 1.0)
    # and every frame of the recording that is within the bound is a partner (checked independently)
    k = 5
    same = rows[(frames.source == frames.source[k]) & (rows != k)]
    angle = np.degrees((rot[k].inv() * rot[same]).magnitude())
    d = frames.wrench[same] - frames.wrench[k]
    inside = ((angle <= 10.0) & (np.linalg.norm(d[:, :3], axis=1) <= 3.0) & (np.linalg.norm(d[:, 3:6], axis=1) <= 0.18)
              & (frames.wrench[same, 2] >= 1.0))
    assert set(table.partners[table.indptr[k]:table.indptr[k + 1]]) == set(same[inside])


def test_partners_are_drawn_from_the_table_and_stay_at_the_given_share(study):
    frames = collect_frames([str(study)])
    table = pair_table(frames, np.arange(len(frames)))
    partner = draw_partners(table, np.random.default_rng(0), stay=0.25)
    stays = partner == table.anchors
    has = table.counts > 0
    assert np.all(stays[~has])
    assert 0.1 < stays[has].mean() < 0.4
    for k in np.flatnonzero(~stays):
        assert partner[k] in table.partners[table.indptr[k]:table.indptr[k + 1]]
    assert np.array_equal(draw_partners(table, np.random.default_rng(0), 0.25), partner)  # from the seed alone
    assert np.all(draw_partners(table, np.random.default_rng(1), stay=1.0) == table.anchors)


def test_a_ranked_move_batch_holds_two_moves_per_image(study):
    from usdemo.model.train import prepare_data

    cfg = TrainConfig(data=[str(study)], backbone="small", image_size=32)
    data = run_to_end(prepare_data(cfg))
    rows = np.arange(20)
    ds = MoveDataset(data.dataset(rows), pair_table(data.frames, rows), seed=3, ranked=True)
    s, p, f, y, a, p0, f0 = ds.__getitems__([0, 1, 2])
    assert s.shape[0] == 3 and p.shape[0] == f.shape[0] == y.shape[0] == p0.shape[0] == 6
    assert torch.equal(p0[:3], p0[3:]) and torch.equal(p0[:3], torch.from_numpy(data.frames.pose[a.numpy()]))
    assert np.array_equal(y.numpy(), data.frames.label[np.concatenate([ds.partner[:3], ds.partner2[:3]])])
    before = ds.partner.copy()
    ds.set_epoch(1)
    assert not np.array_equal(before, ds.partner)


def test_the_ranking_loss_orders_two_moves_of_one_image():
    y = torch.tensor([1, 0, 1, 0, 1, 1])  # pairs (0, 3), (1, 4), (2, 5): the last pair does not differ
    right = torch.tensor([[0.0, 3.0], [0.0, -3.0], [0.0, 0.0], [0.0, -3.0], [0.0, 3.0], [0.0, 5.0]])
    wrong = right.clone()
    wrong[[0, 3]] = wrong[[3, 0]]
    wrong[[1, 4]] = wrong[[4, 1]]
    assert float(rank_loss(right, y)) == pytest.approx(math.log1p(math.exp(-6.0)), rel=1e-5)
    assert float(rank_loss(wrong, y)) == pytest.approx(math.log1p(math.exp(6.0)), rel=1e-5)
    assert float(rank_loss(right, torch.tensor([1, 1, 1, 1, 1, 1]))) == 0.0


def test_a_move_model_without_a_move_scores_the_state_itself():
    torch.manual_seed(0)
    model = build_model("net4", "small", image_size=32, objective="move").eval()
    image = torch.rand(3, 3, 32, 32)
    pose = torch.nn.functional.normalize(torch.randn(3, 4), dim=1)
    wrench = torch.randn(3, 6) + torch.tensor([0, 0, 5.0, 0, 0, 0])
    with torch.no_grad():
        assert torch.allclose(model(image, pose, wrench), model(image, pose, wrench, pose, wrench))
        other = torch.nn.functional.normalize(pose + 0.1, dim=1)
        assert not torch.allclose(model(image, pose, wrench, other, wrench), model(image, pose, wrench))


def test_an_unknown_objective_and_a_move_with_a_force_reference_are_refused(tiny_config):
    with pytest.raises(ConfigError, match="unknown objective"):
        tiny_config.replace(objective="reward").validated()
    with pytest.raises(ConfigError, match="force reference"):
        tiny_config.replace(objective="move", force_reference=True).validated()


def test_the_paper_objective_trains_as_before_the_objectives(tiny_config, tmp_path):
    """A configuration saved before the objectives existed (no objective, no pair settings)
    trains to the very same weights and metrics: same batches, same loss."""
    now = run_to_end(fit(tiny_config.replace(out=str(tmp_path / "now"))))
    saved = {k: v for k, v in tiny_config.replace(out=str(tmp_path / "old")).to_dict().items()
             if k not in ("objective", "stay_fraction", "rank_weight", "patience")}
    old = run_to_end(fit(TrainConfig.from_dict({**saved, "branch_lr_scale": 10.0, "branch_init": 0.1})))
    a, b = torch.load(now.best, weights_only=True), torch.load(old.best, weights_only=True)
    assert a["architecture"]["objective"] == "paper"
    for k in a["model"]:
        assert torch.equal(a["model"][k], b["model"][k]), k
    def metrics(run):  # everything but the clock
        with (tmp_path / run / "metrics.csv").open() as fh:
            return [{k: v for k, v in row.items() if k not in ("seconds", "samples_per_s")} for row in csv.DictReader(fh)]

    assert metrics("now") == metrics("old")


@pytest.mark.slow
def test_the_objective_travels_through_the_checkpoint_and_onnx(tiny_config, tmp_path):
    pytest.importorskip("onnx")
    from usdemo.interop.onnx_export import export_model, read_metadata

    result = run_to_end(fit(tiny_config.replace(objective="move-rank", epochs=2)))
    model, ckpt = load_model(result.best)
    assert model.objective == "move-rank" and ckpt["architecture"]["objective"] == "move-rank"
    assert ckpt["config"]["objective"] == "move-rank"
    assert "test_pairs" in result.report or "pairs" in result.report
    out = export_model(result.best, tmp_path / "m.onnx", check=True)
    props = read_metadata(tmp_path / "m.onnx")
    assert props["objective"] == "move-rank" and "pose_now" in props["inputs"]
    if out["max_abs_diff"] is not None:  # onnxruntime installed: the graph with the state now agrees with PyTorch
        assert out["max_abs_diff"] < 1e-4


def test_early_stopping_stops_on_a_plateau(tiny_config, monkeypatch):
    def flat(*args, **kwargs):
        return {"val_balanced_accuracy": 0.6, "val_loss": 0.5}, None
        yield  # a generator, as _validate is

    monkeypatch.setattr(train_module, "_validate", flat)
    events = []
    result = run_to_end(fit(tiny_config.replace(epochs=8, patience=2, split="none")), events.append)
    epochs = [e.epoch for e in events if e.kind == "epoch"]
    # epoch 1 is the best; 2 and 3 bring nothing better: the run ends before epoch 4
    assert epochs == [1, 2, 3]
    said = [e.message for e in events if e.kind == "status"]
    assert said == ["early stop after epoch 3: no better validation for 2 epoch(s) (best: epoch 1)"]
    assert result.best_epoch == 1
    rows = (json.loads(json.dumps(result.last_metrics)))
    assert rows["epoch"] == 3


class _ByForce(torch.nn.Module):
    """A stand-in model whose log-odds is ``sign`` x Fz of the candidate (no image, no state)."""

    variant = "net4"

    def __init__(self, sign: float, image_weight: float = 0.0):
        super().__init__()
        self.sign, self.image_weight = sign, image_weight

    def forward(self, image, pose, wrench, pose_now=None, wrench_now=None):
        seen = image.float().mean(dim=(1, 2, 3))
        seen = seen.repeat(len(wrench) // len(seen))  # a ranked batch carries each image once for its two moves
        z = self.sign * wrench[:, 2] + self.image_weight * seen
        return torch.stack([torch.zeros_like(z), z], dim=1)


def test_pair_ranking_counts_two_moves_of_one_image_ranked_as_their_labels(study):
    from usdemo.model.engine import StepSettings
    from usdemo.model.train import pair_ranking, prepare_data

    data = run_to_end(prepare_data(TrainConfig(data=[str(study)], backbone="small", image_size=32)))
    frames = data.frames
    # labels that a move's Fz decides: good above the median force
    frames.label = (frames.wrench[:, 2] > np.median(frames.wrench[:, 2])).astype(np.int64)
    settings = StepSettings.for_device(torch.device("cpu"), amp=False, augment=False)
    rows = np.arange(len(frames))
    right = pair_ranking(_ByForce(1.0), data, rows, settings, seed=0)
    wrong = pair_ranking(_ByForce(-1.0), data, rows, settings, seed=0)
    flat = pair_ranking(_ByForce(0.0), data, rows, settings, seed=0)
    assert right == 1.0 and wrong == 0.0 and flat == 0.5
    # a move's effect far below the spread of Q across frames is no ranking: a tie (0.5), not the sign of its last digits
    nearly_flat = pair_ranking(_ByForce(1e-5, image_weight=50.0), data, rows, settings, seed=0)
    clear = pair_ranking(_ByForce(1.0, image_weight=50.0), data, rows, settings, seed=0)
    assert nearly_flat == 0.5 and clear > 0.9


def test_select_ranking_chooses_on_the_ranking_first():
    from usdemo.model.train import _better

    best = {"val_balanced_accuracy": 0.8, "val_loss": 0.4, "val_ranking": 0.55}
    ranks_better = {"val_balanced_accuracy": 0.7, "val_loss": 0.5, "val_ranking": 0.7}
    assert _better(ranks_better, best, "ranking") and not _better(ranks_better, best)
    with pytest.raises(ConfigError, match="select"):
        TrainConfig(select="auc").validated()
