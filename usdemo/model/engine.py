"""The training step, one epoch, and batched prediction: shared by fit, evaluate, ablate."""

from __future__ import annotations

import contextlib
import dataclasses
import os
import time

import numpy as np
import torch
from torch.nn import functional as nnf

from usdemo.errors import ConfigError
from usdemo.model.distributed import DistContext
from usdemo.model.frames import QualityDataset, already_collated, augment_batch, to_unit_float
from usdemo.model.pairs import rank_loss
from usdemo.model.progress import Progress, should_stop


def select_device(name: str = "auto", ctx: DistContext | None = None) -> torch.device:
    """``auto``: CUDA, else Apple MPS, else CPU. Under torchrun each process takes cuda:LOCAL_RANK."""
    ctx = ctx or DistContext()
    name = (name or "auto").lower()
    if name == "auto":
        if torch.cuda.is_available():
            name = "cuda"
        elif getattr(torch.backends, "mps", None) is not None and torch.backends.mps.is_available():
            name = "mps"
        else:
            name = "cpu"
    try:
        device = torch.device(name)
    except RuntimeError:
        raise ConfigError(f"unknown device {name!r}: use auto, cpu, cuda, cuda:N or mps") from None
    if device.type == "cuda":
        if not torch.cuda.is_available():
            raise ConfigError("device cuda asked for, but this torch build sees no CUDA GPU: use --device cpu or auto")
        index = ctx.local_rank if ctx.enabled and device.index is None else (device.index or 0)
        if index >= torch.cuda.device_count():
            raise ConfigError(f"device cuda:{index} does not exist ({torch.cuda.device_count()} GPU(s) visible)")
        device = torch.device("cuda", index)
    elif device.type == "mps" and not (getattr(torch.backends, "mps", None) and torch.backends.mps.is_available()):
        raise ConfigError("device mps asked for, but MPS is not available here: use --device cpu or auto")
    elif device.type not in ("cpu", "cuda", "mps"):
        raise ConfigError(f"device {name!r} is not supported: use auto, cpu, cuda, cuda:N or mps")
    return device


def set_cpu_threads(threads: int | None, ctx: DistContext, device: torch.device) -> None:
    """Several processes on one CPU must share its cores, or they thrash each other."""
    if device.type != "cpu":
        return
    if threads:
        torch.set_num_threads(int(threads))
    elif ctx.local_world_size > 1:
        torch.set_num_threads(max(1, (os.cpu_count() or 1) // ctx.local_world_size))


@dataclasses.dataclass
class StepSettings:
    device: torch.device
    amp_dtype: torch.dtype | None  # None: full precision
    channels_last: bool
    augment: bool
    scaler: torch.amp.GradScaler | None = None

    @classmethod
    def for_device(cls, device: torch.device, amp: bool, augment: bool) -> StepSettings:
        amp_dtype = None
        scaler = None
        if amp and device.type == "cuda":
            amp_dtype = torch.bfloat16 if torch.cuda.is_bf16_supported() else torch.float16
            if amp_dtype == torch.float16:
                scaler = torch.amp.GradScaler("cuda")
        return cls(device, amp_dtype, device.type == "cuda", augment, scaler)

    def autocast(self):
        if self.amp_dtype is None:
            return contextlib.nullcontext()
        return torch.autocast(device_type=self.device.type, dtype=self.amp_dtype)

    def images(self, s: torch.Tensor) -> torch.Tensor:
        s = to_unit_float(s.to(self.device, non_blocking=True))
        if self.channels_last:
            s = s.contiguous(memory_format=torch.channels_last)
        return s


def default_workers(device: torch.device, ctx: DistContext) -> int:
    """On a GPU the step outruns one reading process; on a CPU extra processes would take
    the cores the step needs, and one process already reads faster than the CPU trains."""
    if device.type == "cpu":
        return 0
    return max(1, min(8, (os.cpu_count() or 2) // max(1, ctx.local_world_size) - 1))


def make_loader(dataset: QualityDataset, batch_size: int, sampler=None, num_workers: int | None = 0,
                pin_memory: bool = False):
    """Batches of (S, P, F, y, rows). Cached frames are read in-process (indexing an array
    is faster than any worker); lazily read frames use ``num_workers`` processes."""
    workers = 0 if dataset.cache is not None else int(num_workers or 0)
    return torch.utils.data.DataLoader(
        dataset,
        batch_size=batch_size,
        sampler=sampler,
        shuffle=False,
        num_workers=workers,
        collate_fn=already_collated,
        pin_memory=pin_memory,
        persistent_workers=workers > 0,
    )


def train_one_epoch(model, loader, optimizer, settings: StepSettings, ctx: DistContext, *,
                    generator: torch.Generator, stop=None, max_steps: int | None = None,
                    stage: str = "", epoch: int = 0, epochs: int = 0, rank_weight: float = 0.0,
                    class_weights: torch.Tensor | None = None):
    """Yields a ``step`` Progress per batch; returns {loss, accuracy, samples, seconds, stopped}.

    Batches are (S, P, F, y, rows) or, from a :class:`~usdemo.model.pairs.MoveDataset`,
    (S, P', F', y', rows, P_t, F_t); a ranked one adds ``rank_weight`` x the ranking loss
    between the two moves of each image. ``class_weights`` (2,) weigh the cross-entropy per class.
    """
    model.train()
    steps = len(loader) if max_steps is None else min(len(loader), max_steps)
    ranked = bool(getattr(loader.dataset, "ranked", False)) and rank_weight > 0
    loss_sum = correct = seen = 0.0
    t0 = time.perf_counter()
    stopped = False
    for step, (s, p, f, y, _rows, *now) in enumerate(loader, start=1):
        if step > steps:
            break
        s = settings.images(s)
        if settings.augment:
            s = augment_batch(s, generator)
        p, f, y, *now = (t.to(settings.device, non_blocking=True) for t in (p, f, y, *now))
        with settings.autocast():
            logits = model(s, p, f, *now)
        loss = nnf.cross_entropy(logits.float(), y, weight=class_weights)
        if ranked:
            loss = loss + rank_weight * rank_loss(logits, y)
        optimizer.zero_grad(set_to_none=True)
        if settings.scaler is not None:
            settings.scaler.scale(loss).backward()
            settings.scaler.step(optimizer)
            settings.scaler.update()
        else:
            loss.backward()
            optimizer.step()
        n = len(y)
        loss_value = float(loss.detach())
        loss_sum += loss_value * n
        correct += float((logits.detach().argmax(1) == y).sum())
        seen += n
        yield Progress("step", stage, epoch, epochs, step, steps, loss_value)
        if ctx.any(should_stop(stop)):
            stopped = True
            break
    loss_sum, correct, seen = ctx.all_reduce_sum([loss_sum, correct, seen])
    seconds = time.perf_counter() - t0
    return {
        "loss": loss_sum / seen if seen else float("nan"),
        "accuracy": correct / seen if seen else float("nan"),
        "samples": int(seen),
        "seconds": seconds,
        "samples_per_s": seen / seconds if seconds > 0 else float("nan"),
        "stopped": stopped,
    }


@torch.no_grad()
def predict(model, dataset: QualityDataset, settings: StepSettings, ctx: DistContext, *,
            batch_size: int = 64, num_workers: int | None = 0, stop=None, stage: str = "eval"):
    """P(good) for every row of ``dataset``, sharded over ranks. Yields ``eval`` Progress,
    returns (rows, p_good) in the dataset's row order (or None if stopped)."""
    model.eval()
    positions = np.arange(len(dataset))[ctx.rank :: ctx.world_size]
    loader = make_loader(dataset, batch_size, sampler=positions.tolist(), num_workers=num_workers)
    rows_out, probs_out = [], []
    total = len(loader)
    for step, (s, p, f, _y, rows, *now) in enumerate(loader, start=1):
        s = settings.images(s)
        p, f, *now = (t.to(settings.device) for t in (p, f, *now))
        with settings.autocast():
            logits = model(s, p, f, *now)
        probs_out.append(torch.softmax(logits.float(), dim=1)[:, 1].cpu().numpy())
        rows_out.append(rows.numpy())
        yield Progress("eval", stage, step=step, steps=total)
        if should_stop(stop) and not ctx.enabled:
            return None
    rows = np.concatenate(rows_out) if rows_out else np.zeros(0, dtype=np.int64)
    probs = np.concatenate(probs_out) if probs_out else np.zeros(0, dtype=np.float32)
    rows, probs = ctx.gather_rows(rows, probs)
    order = np.argsort(rows, kind="stable")
    rows, probs = rows[order], probs[order]
    # Map back to the dataset's own row order.
    lookup = np.searchsorted(rows, dataset.rows)
    return dataset.rows, probs[lookup]
