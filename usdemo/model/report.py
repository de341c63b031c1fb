"""The sentences that report a model job's progress and result, written once for every front end.

The CLI prints them; the Model tab shows the same lines. Each takes what a job yields
(a Progress record or the result of ``fit``, ``evaluate``, ``ablate``) and returns text.
"""

from __future__ import annotations

import math


def fmt(v) -> str:
    return "n/a" if v is None or (isinstance(v, float) and math.isnan(v)) else f"{v:.3f}"


def epoch_line(event) -> str:
    """One line per finished epoch of training."""
    m = event.metrics
    return (f"{event.stage:>5} epoch {event.epoch}/{event.epochs}: loss {fmt(m.get('train_loss'))}, "
            f"train acc {fmt(m.get('train_accuracy'))}, val acc {fmt(m.get('val_accuracy'))}, "
            f"balanced {fmt(m.get('val_balanced_accuracy'))}, ROC-AUC {fmt(m.get('val_roc_auc'))}"
            + (f", move ranking {fmt(m['val_ranking'])}" if m.get("val_ranking") is not None else "")
            + f" ({m.get('samples_per_s', 0):.0f} samples/s)")


def training_summary(result) -> list[str]:
    """What a finished training run did: the split, the best epoch, where it is."""
    split = result.split
    held = ", ".join(split["val_subjects"]) or "none"
    lines = [f"split: {split['kind']}; train subjects {', '.join(split['train_subjects'])}; validation {held}"]
    if split["leaky"]:
        lines.append("note: random frame split: validation frames have near copies in training (leaky); numbers are optimistic")
    if result.best:
        lines.append(f"best epoch {result.best_epoch}: val balanced accuracy {fmt(result.best_metrics.get('val_balanced_accuracy'))}"
                     f" -> {result.best}")
    if getattr(result, "sensitivity", None):
        from usdemo.model.sensitivity import describe

        lines.append(describe(result.sensitivity))
    lines.append(f"run folder: {result.out}")
    return lines


def evaluation_summary(result: dict) -> list[str]:
    """A checkpoint's evaluation: overall, confusion, per subject, and whether it is optimistic."""
    lines = [
        f"{result['checkpoint']}: {result['variant']} / {result['backbone']} {result['image_size']}px, "
        f"{result['n']} labelled frames from {result['recordings']} recording(s), labels {', '.join(result['label_sources'])}",
        f"accuracy {fmt(result['accuracy'])}  balanced {fmt(result['balanced_accuracy'])}  "
        f"ROC-AUC {fmt(result['roc_auc'])}  F1 {fmt(result['f1'])}  ECE {fmt(result['ece'])}",
    ]
    (tn, fp), (fn, tp) = result["confusion"]
    lines.append(f"confusion (rows true bad/good, columns predicted bad/good): [[{tn}, {fp}], [{fn}, {tp}]]")
    for subject, m in result["per_subject"].items():
        lines.append(f"  {subject}: n {m['n']}, accuracy {fmt(m['accuracy'])}, balanced {fmt(m['balanced_accuracy'])}, "
                     f"ROC-AUC {fmt(m['roc_auc'])}")
    if result.get("sensitivity"):
        from usdemo.model.sensitivity import describe

        lines.append(describe(result["sensitivity"]))
    if result["leaky"]:
        lines.append(f"note: subject(s) {', '.join(result['subjects_seen_in_training'])} were in the training set: "
                     "these numbers are optimistic")
    return lines


def ablation_run_line(event) -> str:
    """One line per finished training run of an ablation."""
    if event.result is None:  # finished by an earlier run, read back
        return event.message
    m = event.result.last_metrics
    return f"{event.stage}: train acc {fmt(m.get('train_accuracy'))}, val acc {fmt(m.get('val_accuracy'))}"


def ablation_summary(result, out) -> list[str]:
    """The ablation table and the files written."""
    return [result.table, f"wrote {out}/ablation.csv, ablation.json, ablation.md" + (", ablation.png" if result.chart else "")]
