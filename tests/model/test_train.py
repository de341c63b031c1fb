"""fit(): a short run and its checkpoints, exact resume, the stop flag, checkpoint safety."""

import csv
import pickle
import threading

import numpy as np
import pytest
import torch

from usdemo.errors import ConfigError
from usdemo.model import CheckpointError, evaluate, fit, load_checkpoint, load_model, resume_config, run_to_end
from usdemo.model.checkpoint import FORMAT


def _events(job):
    events = []
    result = run_to_end(job, events.append)
    return result, events


def test_two_step_run_writes_checkpoints_that_round_trip(tiny_config, tmp_path):
    cfg = tiny_config.replace(max_steps=2, epochs=1, warm_start_epochs=1)
    result, events = _events(fit(cfg))
    kinds = [e.kind for e in events]
    assert kinds[0] == "prepare" and kinds[-1] == "done" and kinds.count("epoch") == 2
    assert [e.step for e in events if e.kind == "step"] == [1, 2, 1, 2]
    run = tmp_path / "run"
    assert {"best.pt", "last.pt", "metrics.csv", "report.json", "split.json", "config.json"} <= {p.name for p in run.iterdir()}
    assert sorted(p.name for p in run.glob("epoch-*.pt")) == ["epoch-001-warm.pt", "epoch-002-joint.pt"]
    rows = list(csv.DictReader((run / "metrics.csv").read_text().splitlines()))
    assert [r["stage"] for r in rows] == ["warm", "joint"]
    ckpt = load_checkpoint(run / "best.pt")
    for key in ("model", "optimizer", "epoch", "config", "normalization", "variant", "software_version"):
        assert key in ckpt
    assert ckpt["variant"] == "net4" and ckpt["split"]["val_subjects"] == ["s3"] and not ckpt["split"]["leaky"]
    model, _ = load_model(run / "best.pt")
    s = torch.rand(2, 3, 32, 32)
    p, f = torch.tensor([[1.0, 0, 0, 0]] * 2), torch.zeros(2, 6)
    state = {k: v for k, v in ckpt["model"].items()}
    twin = type(model)("net4", "small", image_size=32)
    twin.load_state_dict(state)
    twin.eval()
    assert torch.equal(model(s, p, f), twin(s, p, f))
    assert result.report["n"] == result.split["n_val"] and "per_subject" in result.report


def _weights(path):
    return load_checkpoint(path)["model"]


def _same(a, b):
    assert a.keys() == b.keys()
    for k in a:
        assert torch.allclose(a[k].float(), b[k].float(), atol=1e-6, rtol=1e-5), k


def test_resume_continues_exactly(tiny_config, tmp_path):
    straight = tiny_config.replace(out=str(tmp_path / "straight"), epochs=2, max_steps=3)
    run_to_end(fit(straight))
    first = tiny_config.replace(out=str(tmp_path / "split"), epochs=1, max_steps=3)
    run_to_end(fit(first))
    resumed = resume_config(tmp_path / "split" / "last.pt", epochs=2)
    run_to_end(fit(resumed))
    _same(_weights(tmp_path / "straight" / "last.pt"), _weights(tmp_path / "split" / "last.pt"))
    assert load_checkpoint(tmp_path / "split" / "last.pt")["optimizer"]["state"]
    rows = list(csv.DictReader((tmp_path / "split" / "metrics.csv").read_text().splitlines()))
    assert [r["epoch"] for r in rows] == ["1", "2"]


def test_stop_then_resume_across_the_warm_start(tiny_config, tmp_path):
    straight = tiny_config.replace(out=str(tmp_path / "a"), epochs=1, warm_start_epochs=1, max_steps=2)
    run_to_end(fit(straight))
    stop = threading.Event()
    cut = straight.replace(out=str(tmp_path / "b"))
    job, events = fit(cut, stop=stop), []
    for event in job:
        events.append(event)
        if event.kind == "step" and event.stage == "joint":
            stop.set()
    assert events[-1].kind == "stopped" and events[-1].result.stopped
    assert load_checkpoint(tmp_path / "b" / "last.pt")["stage"] == "warm"
    run_to_end(fit(resume_config(tmp_path / "b" / "last.pt")))
    _same(_weights(tmp_path / "a" / "last.pt"), _weights(tmp_path / "b" / "last.pt"))


def test_resume_refuses_other_data(tiny_config, tmp_path, study):
    run_to_end(fit(tiny_config.replace(max_steps=1)))
    other = resume_config(tmp_path / "run" / "last.pt", data=[str(study / "s1.h5"), str(study / "s2.h5")], epochs=2)
    with pytest.raises(CheckpointError, match="other data"):
        run_to_end(fit(other))
    with pytest.raises(ConfigError, match="lr cannot change"):
        resume_config(tmp_path / "run" / "last.pt", lr=0.5)
    with pytest.raises(ConfigError, match="already holds a run"):
        run_to_end(fit(tiny_config))


class Payload:
    """A class pickle must import to load: what a malicious checkpoint would carry."""

    def __reduce__(self):
        return (print, ("this ran on load",))


def test_unsafe_or_foreign_checkpoints_are_refused(tmp_path):
    evil = tmp_path / "evil.pt"
    torch.save({"format": FORMAT, "model": Payload()}, evil)
    with pytest.raises(CheckpointError, match="arbitrary code"):
        load_checkpoint(evil)
    custom = tmp_path / "custom.pt"
    with custom.open("wb") as fh:
        pickle.dump({"format": FORMAT, "x": Payload()}, fh)
    with pytest.raises(CheckpointError, match="arbitrary code"):
        load_checkpoint(custom)
    plain = tmp_path / "plain.pt"
    torch.save({"features.0.weight": torch.zeros(1)}, plain)
    with pytest.raises(CheckpointError, match="not a usdemo"):
        load_checkpoint(plain)
    torn = tmp_path / "torn.pt"
    torn.write_bytes(plain.read_bytes()[:40])
    with pytest.raises(CheckpointError, match="not a readable"):
        load_checkpoint(torn)
    with pytest.raises(CheckpointError, match="does not exist"):
        load_checkpoint(tmp_path / "nope.pt")


def test_evaluate_reports_and_flags_trained_subjects(tiny_config, tmp_path, study):
    run_to_end(fit(tiny_config.replace(max_steps=1)))
    report = run_to_end(evaluate(tmp_path / "run" / "best.pt", [str(study)]))
    for key in ("accuracy", "balanced_accuracy", "roc_auc", "f1", "ece", "confusion", "per_subject"):
        assert key in report
    assert report["leaky"] and report["subjects_seen_in_training"] == ["s1", "s2"]
    held_out = run_to_end(evaluate(tmp_path / "run" / "best.pt", [str(study / "s3.h5")]))
    assert not held_out["leaky"] and list(held_out["per_subject"]) == ["s3"]


def test_bad_configs_are_one_line_errors(tiny_config, tmp_path):
    for change, match in [({"variant": "net9"}, "variant"), ({"image_size": 40}, "multiple of 32"),
                          ({"epochs": 0, "warm_start_epochs": 0}, "nothing to train"),
                          ({"pretrained": str(tmp_path / "none.pth")}, "do not exist"),
                          ({"device": "cuda:7"} if not torch.cuda.is_available() else {"device": "tpu"}, "device")]:
        with pytest.raises(ConfigError, match=match):
            run_to_end(fit(tiny_config.replace(**change)))


def test_random_split_is_reported_leaky(tiny_config, tmp_path):
    result = run_to_end(fit(tiny_config.replace(split="random", max_steps=1)))
    assert result.split["leaky"] and result.report["leaky"]
    assert np.isclose(result.split["n_val"], 0.2 * (result.split["n_val"] + result.split["n_train"]), atol=1)


@pytest.mark.parametrize("variant", ["net1", "net3", "net4"])
def test_joint_model_starts_as_the_warm_start_classifier(variant):
    from usdemo.model import build_model
    from usdemo.model.train import _warm_start

    torch.manual_seed(0)
    classifier = build_model("image", "small", image_size=32).eval()
    joint = build_model(variant, "small", image_size=32).eval()
    _warm_start(joint, classifier.state_dict(), "test")
    s, p, f = torch.rand(4, 3, 32, 32), torch.randn(4, 4), torch.randn(4, 6)
    with torch.no_grad():
        assert torch.allclose(joint(s, p, f), classifier(s), atol=1e-6)


def test_lazy_frames_with_worker_processes_train_the_same(tiny_config, tmp_path):
    cached = tiny_config.replace(out=str(tmp_path / "cached"), max_steps=2)
    lazy = tiny_config.replace(out=str(tmp_path / "lazy"), max_steps=2, cache="no", num_workers=2)
    run_to_end(fit(cached))
    _, events = _events(fit(lazy))
    assert "load" not in {e.kind for e in events}  # nothing preloaded: workers read the files
    _same(_weights(tmp_path / "cached" / "last.pt"), _weights(tmp_path / "lazy" / "last.pt"))


def test_the_warm_start_is_a_checkpoint_validation_may_keep(tiny_config, tmp_path, study):
    """A joint stage that only hurts (a learning rate that wrecks it) falls back on epoch 0: the start itself."""
    warm = run_to_end(fit(tiny_config.replace(variant="image", epochs=0, warm_start_epochs=2, out=str(tmp_path / "warm"),
                                              val_subject="s3")))
    hurt = run_to_end(fit(tiny_config.replace(variant="net4", epochs=2, warm_start_epochs=0, init_from=warm.best,
                                              lr=50.0, out=str(tmp_path / "net4"), val_subject="s3")))
    assert hurt.best_epoch == 0 and torch.load(hurt.best, weights_only=True)["epoch"] == 0
    start, joint = torch.load(warm.best, weights_only=True)["model"], torch.load(hurt.best, weights_only=True)["model"]
    assert all(torch.equal(v, joint[k]) for k, v in start.items() if k.startswith("encoder."))
    width = start["head.0.weight"].shape[1]  # the image columns: the classifier's; pose/force columns: small
    assert torch.equal(joint["head.0.weight"][:, :width], start["head.0.weight"])
    columns = joint["head.0.weight"][:, width:]  # branch_init x the layer's default init, U(+-1/sqrt(fan_in))
    assert columns.any() and columns.abs().max() <= 0.1 / joint["head.0.weight"].shape[1] ** 0.5 + 1e-7
    assert hurt.best_metrics["train_accuracy"] == pytest.approx(warm.best_metrics["train_accuracy"])
    kept = run_to_end(fit(tiny_config.replace(variant="net4", epochs=2, warm_start_epochs=0, init_from=warm.best,
                                              lr=50.0, start_candidate=False, out=str(tmp_path / "net4-no"),
                                              val_subject="s3")))
    assert kept.best_epoch >= 1  # without it, the wrecked epochs are all there is to choose from


def test_the_image_only_model_goes_on_training_from_a_checkpoint(tiny_config, tmp_path):
    """The ablation's equal budget: image-only continues from the warm start for the same epochs as Net1-Net4."""
    warm = run_to_end(fit(tiny_config.replace(variant="image", epochs=0, warm_start_epochs=1, out=str(tmp_path / "warm"),
                                              val_subject="s3")))
    more = run_to_end(fit(tiny_config.replace(variant="image", epochs=2, warm_start_epochs=0, init_from=warm.best,
                                              out=str(tmp_path / "more"), val_subject="s3", start_candidate=False)))
    rows = (tmp_path / "more" / "metrics.csv").read_text().splitlines()
    assert len(rows) == 1 + 2 and more.best_epoch in (1, 2)
    ckpt = torch.load(more.last, weights_only=True)
    assert ckpt["architecture"]["variant"] == "image" and ckpt["epoch"] == 2
    with pytest.raises(ConfigError, match="continue an image-only checkpoint"):
        tiny_config.replace(variant="image", epochs=2, warm_start_epochs=0).validated()
