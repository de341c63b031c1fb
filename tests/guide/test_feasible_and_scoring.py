"""Feasible sets come from the training subjects only; the cached embedding scores as the full network does."""

import numpy as np
import pytest
import torch

from usdemo.guide import FeasibleSet, FeasibleSetError, FullForwardScorer, ModelScorer, load_for_run, make_for_run
from usdemo.guide.feasible import FILENAME
from usdemo.model import collect_frames, load_checkpoint, load_model
from usdemo.model.network import build_model


def test_training_writes_sets_of_the_training_subjects_only(tiny_run):
    sets = load_for_run(tiny_run / "best.pt")
    split = load_checkpoint(tiny_run / "best.pt")["split"]
    assert split["val_subjects"] == ["s3"]
    assert sets.subjects == ("s1", "s2")
    assert len(sets) == split["n_train"]
    frames = collect_frames([load_checkpoint(tiny_run / "best.pt")["config"]["data"][0]])
    held = frames.subject == "s3"
    # no demonstrated state of the held-out subject is in the set
    held_rows = np.concatenate([frames.pose[held], frames.wrench[held]], 1).astype(np.float32)
    set_rows = np.concatenate([sets.pose, sets.wrench], 1).astype(np.float32)
    assert not (held_rows[:, None, :] == set_rows[None, :, :]).all(-1).any()
    assert np.all(sets.pose[:, 0] >= 0)


def test_guidance_reads_the_file_training_writes_with_the_models_own_format():
    """The format lives in usdemo.model.guide_sets (training must not import the guide package);
    guide.feasible hands on the same names, and evaluate still offers scored_report."""
    import usdemo.guide.feasible as feasible
    import usdemo.model.guide_sets as guide_sets
    from usdemo.model.evaluate import scored_report
    from usdemo.model.metrics import scored_report as in_metrics

    for name in ("FILENAME", "FeasibleSet", "FeasibleSetError", "from_frames", "write_for_run"):
        assert getattr(feasible, name) is getattr(guide_sets, name)
    assert scored_report is in_metrics


def test_a_run_without_sets_says_how_to_make_them(tiny_run, tmp_path):
    import shutil

    run = tmp_path / "old-run"
    shutil.copytree(tiny_run, run)
    (run / FILENAME).unlink()
    with pytest.raises(FeasibleSetError, match=f"usdemo guide-sets {run}"):
        load_for_run(run / "best.pt")
    path, made = make_for_run(run / "best.pt")
    again = FeasibleSet.load(path)
    original = load_for_run(tiny_run)
    assert again.subjects == original.subjects == ("s1", "s2")
    assert np.array_equal(again.pose, original.pose) and np.array_equal(again.wrench, original.wrench)


@pytest.mark.parametrize("variant", ["net1", "net2", "net3", "net4"])
def test_cached_embedding_scores_equal_the_full_forward(variant):
    torch.manual_seed(0)
    model = build_model(variant, "small", image_size=32).eval()
    rng = np.random.default_rng(0)
    image = rng.integers(0, 256, (40, 48, 3), dtype=np.uint8)
    quats = rng.normal(size=(25, 4))
    quats /= np.linalg.norm(quats, axis=1, keepdims=True)
    wrenches = rng.normal(0, 2, (25, 6)) + [0, 0, 6, 0, 0, 0]
    fast, slow = ModelScorer(model, 32), FullForwardScorer(model, 32)
    fast.begin(image)
    slow.begin(image)
    a, b = fast.score(quats, wrenches), slow.score(quats, wrenches)
    assert np.max(np.abs(a - b)) <= 1e-5
    assert fast.evaluations == slow.evaluations == 25


def test_the_checkpoint_model_scores_alike(tiny_run):
    model, ckpt = load_model(tiny_run / "best.pt")
    size = ckpt["architecture"]["image_size"]
    image = np.random.default_rng(1).integers(0, 256, (40, 48, 3), dtype=np.uint8)
    fast, slow = ModelScorer(model, size), FullForwardScorer(model, size)
    q = np.tile([1.0, 0, 0, 0], (10, 1))
    w = np.tile([0, 0, 5.0, 0, 0, 0], (10, 1)) + np.linspace(0, 4, 10)[:, None] * [0, 0, 1, 0, 0, 0]
    fast.begin(image), slow.begin(image)
    assert np.allclose(fast.score(q, w), slow.score(q, w), atol=1e-5, rtol=0)
