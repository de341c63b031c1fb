"""Score a trained checkpoint on labelled recordings (``usdemo evaluate``)."""

from __future__ import annotations

import numpy as np

from usdemo.model.checkpoint import load_model
from usdemo.model.config import TrainConfig
from usdemo.model.distributed import DistContext
from usdemo.model.engine import StepSettings, default_workers, predict, select_device
from usdemo.model.metrics import scored_report
from usdemo.model.progress import Progress
from usdemo.model.sensitivity import on_rows as sensitivity_on_rows
from usdemo.model.train import prepare_data

__all__ = ["evaluate", "scored_report"]  # scored_report lives in metrics, below training and evaluation


def evaluate(checkpoint, data, labels: str = "auto", device: str = "auto", batch_size: int = 64,
             num_workers: int | None = None, cache: str = "auto", stop=None, opener=None,
             with_scores: bool = False):
    """A generator of Progress; returns (and attaches to the ``done`` event) the report:
    accuracy, balanced_accuracy, roc_auc, f1, precision, recall, log_loss, ece,
    confusion, per_subject, ``sensitivity`` (usdemo.model.sensitivity), plus ``leaky`` when evaluated subjects were trained on; with
    ``with_scores`` also ``scores`` (label, p_good, subject per frame) for curves."""
    model, ckpt = load_model(checkpoint)
    arch = ckpt["architecture"]
    cfg = TrainConfig(data=list(data), labels=labels, backbone=arch["backbone"], image_size=arch["image_size"],
                      cache=cache, num_workers=num_workers, device=device)
    prepared = yield from prepare_data(cfg, opener=opener)
    if ckpt.get("config", {}).get("force_reference"):
        prepared = prepared.with_force_reference()
    frames = prepared.frames
    torch_device = select_device(device)
    model.to(torch_device)
    if num_workers is None:
        num_workers = default_workers(torch_device, DistContext())
    settings = StepSettings.for_device(torch_device, amp=False, augment=False)
    scored = yield from predict(model, prepared.dataset(np.arange(len(frames))), settings, DistContext(),
                                batch_size=batch_size, num_workers=num_workers, stop=stop)
    if scored is None:
        yield Progress("stopped", "eval", message="evaluation stopped")
        return None
    rows, p_good = scored
    out = scored_report(frames, rows, p_good)
    trained_on = set(ckpt.get("split", {}).get("train_subjects", []))
    seen = sorted(trained_on & set(frames.subjects()))
    out.update({
        "checkpoint": str(checkpoint),
        "variant": arch["variant"],
        "backbone": arch["backbone"],
        "image_size": arch["image_size"],
        "label_sources": sorted({s.label_source for s in frames.sources}),
        "recordings": len(frames.sources),
        # Frames of a subject the model was trained on score optimistically.
        "leaky": bool(seen),
        "subjects_seen_in_training": seen,
    })
    # how much Q depends on pose and force, on these frames: for a checkpoint from before
    # training recorded it, this is where the figure comes from (usdemo.model.sensitivity)
    out["sensitivity"] = sensitivity_on_rows(model, prepared, rows, "evaluated frames")
    if with_scores:
        out["scores"] = {"label": frames.label[rows], "p_good": np.asarray(p_good), "subject": frames.subject[rows]}
    yield Progress("done", "eval", message="evaluation finished", metrics=out, result=out)
    return out
