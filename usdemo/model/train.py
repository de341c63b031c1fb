"""``fit(config)``: the paper's recipe (image-only warm start, then joint training) as a generator.

Each epoch of each stage is seeded from (seed, stage, epoch) alone: the sampler's
permutation, dropout and augmentation. That is what makes ``resume`` exact: an epoch
run after a resume draws the same numbers it would have drawn in a straight run.
"""

from __future__ import annotations

import csv
import dataclasses
import json
import math
import warnings
from pathlib import Path

import numpy as np
import torch
from torch.utils.data.distributed import DistributedSampler

from usdemo.errors import ConfigError
from usdemo.model import distributed
from usdemo.model.checkpoint import (
    CheckpointError,
    load_checkpoint,
    model_from_checkpoint,
    prune_epoch_checkpoints,
    save_checkpoint,
)
from usdemo.model.config import RESUME_OVERRIDES, TrainConfig
from usdemo.model.data import LabelledFrames, Normalization, collect_frames
from usdemo.model.engine import (
    StepSettings,
    default_workers,
    make_loader,
    predict,
    select_device,
    set_cpu_threads,
    train_one_epoch,
)
from usdemo.model.frames import FrameStore, QualityDataset, cache_bytes, preload
from usdemo.model.guide_sets import write_for_run
from usdemo.model.metrics import classification_metrics, jsonable, scored_report
from usdemo.model.network import IMAGE_ONLY, MOVE_INPUTS, build_model, load_pretrained_features
from usdemo.model.pairs import MoveDataset, pair_table
from usdemo.model.progress import Progress
from usdemo.model.sensitivity import FLAT_RATIO
from usdemo.model.sensitivity import on_rows as sensitivity_on_rows
from usdemo.model.splits import Split, make_split

CSV_FIELDS = (
    "global_epoch", "stage", "epoch", "train_loss", "train_accuracy", "val_loss", "val_accuracy",
    "val_balanced_accuracy", "val_roc_auc", "val_f1", "val_ece", "lr", "seconds", "samples_per_s",
)


@dataclasses.dataclass
class PreparedData:
    """Samples and their pixels, read once (an ablation trains many models on them)."""

    frames: LabelledFrames
    store: FrameStore
    cache: np.ndarray | None

    def dataset(self, rows) -> QualityDataset:
        return QualityDataset(self.frames, rows, self.store, self.cache)

    def pairs(self, rows, seed: int, stay: float, ranked: bool = False) -> MoveDataset:
        """Move pairs anchored at ``rows`` (usdemo.model.pairs), partners within one recording and the bound."""
        return MoveDataset(self.dataset(rows), pair_table(self.frames, rows), seed, stay, ranked)

    def with_force_reference(self) -> PreparedData:
        """The same samples and pixels, the wrench extended by Fz / force reference."""
        return PreparedData(self.frames.with_force_reference(), self.store, self.cache)


@dataclasses.dataclass
class FitResult:
    out: str | None
    best: str | None
    last: str | None
    best_epoch: int
    best_metrics: dict
    report: dict
    split: dict
    stopped: bool = False
    last_metrics: dict = dataclasses.field(default_factory=dict)
    test_report: dict = dataclasses.field(default_factory=dict)  # the held-out test subjects, scored once
    test_scores: tuple | None = None  # (rows, p_good) of the test set
    sensitivity: dict = dataclasses.field(default_factory=dict)  # usdemo.model.sensitivity's figure of best.pt


def prepare_data(cfg: TrainConfig, frames: LabelledFrames | None = None, opener=None):
    """Collect the samples and (if they fit ``cache_mb``) read their pixels. A generator."""
    if frames is None:
        yield Progress("prepare", message="reading labels and sensor samples")
        frames = collect_frames(cfg.data, cfg.labels, opener=opener)
    size = cfg.input_size
    store = FrameStore([s.path for s in frames.sources], size, opener=opener)
    fits = cache_bytes(len(frames), size) <= cfg.cache_mb * 2**20
    cache = None
    if cfg.cache == "yes" or (cfg.cache == "auto" and fits):
        loading = preload(frames, store)
        while True:
            try:
                done, total = next(loading)
            except StopIteration as end:
                cache = end.value
                break
            yield Progress("load", step=done, steps=total, message="reading frames")
    return PreparedData(frames, store, cache)


def _seed(base: int, stage_index: int, epoch: int) -> int:
    return (int(base) * 1_000_003 + stage_index * 10_007 + epoch + 1) % (2**63 - 1)


def resume_config(checkpoint, **changes) -> TrainConfig:
    """The configuration a checkpoint was trained with, ready to continue it.

    Only the fields in RESUME_OVERRIDES (epochs, out, device, workers, ...) may change;
    anything else would not be the same run.
    """
    saved = TrainConfig.from_dict(load_checkpoint(checkpoint)["config"])
    fixed = sorted(k for k, v in changes.items() if k not in RESUME_OVERRIDES + ("data",) and getattr(saved, k) != v)
    if fixed:
        raise ConfigError(f"{', '.join(fixed)} cannot change when resuming (the run continues exactly as saved): "
                          "start a new run instead")
    return saved.replace(**{**changes, "resume": str(checkpoint)})


def _resumed(cfg: TrainConfig) -> tuple[TrainConfig, dict]:
    """The saved configuration, with ``cfg``'s values for RESUME_OVERRIDES (build ``cfg``
    with :func:`resume_config` to keep the rest); data and out default to the saved run's."""
    ckpt = load_checkpoint(cfg.resume)
    saved = TrainConfig.from_dict(ckpt["config"])
    overrides = {k: getattr(cfg, k) for k in RESUME_OVERRIDES}
    overrides["data"] = list(cfg.data) or saved.data
    overrides["out"] = cfg.out or str(Path(cfg.resume).resolve().parent)
    return saved.replace(**overrides), ckpt


def _stages(cfg: TrainConfig) -> list[tuple[str, str, int]]:
    stages = []
    if cfg.warm_epochs:
        stages.append(("warm", IMAGE_ONLY, cfg.warm_epochs))
    if cfg.epochs and (cfg.variant != IMAGE_ONLY or cfg.init_from):
        # an image-only model started from a checkpoint goes on training as the second stage
        # (the ablation's equal budget: every model gets the same epochs after the warm start)
        stages.append(("joint", cfg.variant, cfg.epochs))
    return stages


def _warm_start(model, classifier_state: dict, source: str, branch_init: float = 0.0) -> None:
    """Start the joint model as the image-only classifier it follows.

    The encoder is copied; so is the classifier's head, into the image columns of the
    joint head's first layer. The pose/force columns keep that layer's own default
    initialization scaled by ``branch_init``: small, so the joint model begins by
    predicting almost what the classifier predicts, but not zero. With zero columns no
    gradient reaches the pose/force MLP (its output is multiplied by them) and the
    columns themselves grow only as fast as the classifier's small residual error
    allows: at lr 1e-3 to 1e-2 the branch stayed at zero (docs/model.md). ``branch_init``
    0 gives the old exact copy.
    """
    sub = {k[len("encoder."):]: v for k, v in classifier_state.items() if k.startswith("encoder.")}
    try:
        model.encoder.load_state_dict(sub, strict=True)
    except RuntimeError:
        raise CheckpointError(f"{source}: its image encoder does not fit the {model.encoder.preset.name} backbone") from None
    w0, b0 = classifier_state.get("head.0.weight"), classifier_state.get("head.0.bias")
    w3, b3 = classifier_state.get("head.3.weight"), classifier_state.get("head.3.bias")
    if any(t is None for t in (w0, b0, w3, b3)) or model.head[0].weight.shape[0] != w0.shape[0]:
        return  # an encoder-only source: the head starts fresh
    with torch.no_grad():
        first = model.head[0]
        first.weight[:, w0.shape[1]:] *= float(branch_init)
        first.weight[:, : w0.shape[1]] = w0
        first.bias.copy_(b0)
        model.head[3].weight.copy_(w3)
        model.head[3].bias.copy_(b3)


def make_optimizer(model, cfg: TrainConfig) -> torch.optim.Optimizer:
    """SGD; a model with a pose/force branch gets two parameter groups: the image encoder
    at ``lr``, the pose/force MLP(s) and the head at ``lr * branch_lr_scale``.

    The groups (and their rates) are in the optimizer's state dict, so a resume restores them.
    """
    kwargs = {"momentum": cfg.momentum, "weight_decay": cfg.weight_decay}
    if model.variant == IMAGE_ONLY or cfg.branch_lr_scale == 1.0:
        return torch.optim.SGD(model.parameters(), lr=cfg.lr, **kwargs)
    encoder = [p for n, p in model.named_parameters() if n.startswith("encoder.")]
    branch = [p for n, p in model.named_parameters() if not n.startswith("encoder.")]
    return torch.optim.SGD([{"params": encoder, "lr": cfg.lr, "name": "encoder"},
                            {"params": branch, "lr": cfg.lr * cfg.branch_lr_scale, "name": "branch"}],
                           lr=cfg.lr, **kwargs)


def _build_stage_model(cfg, stage, variant, stage_index, norm, warm_state, device):
    torch.manual_seed(_seed(cfg.seed, stage_index, -1))
    model = build_model(variant, cfg.backbone, cfg.dropout, norm, cfg.input_size, cfg.objective)
    if stage == "joint" and warm_state is not None:
        _warm_start(model, warm_state, "the warm-start classifier", cfg.branch_init)
    elif stage == "joint" and cfg.init_from:
        init = load_checkpoint(cfg.init_from)
        if init["architecture"]["backbone"] != cfg.backbone:
            raise ConfigError(f"{cfg.init_from} has a {init['architecture']['backbone']} encoder, not {cfg.backbone}")
        _warm_start(model, init["model"], cfg.init_from, cfg.branch_init)
    elif cfg.pretrained:
        path = Path(cfg.pretrained)
        if not path.is_file():
            raise ConfigError(f"pretrained weights {path} do not exist (nothing is downloaded: give a local torchvision file)")
        try:
            state = torch.load(path, map_location="cpu", weights_only=True)
        except Exception as exc:  # any failure to read the file is the user's to fix
            raise ConfigError(f"cannot read pretrained weights {path}: {type(exc).__name__}") from None
        load_pretrained_features(model, state, str(path))
    model.to(device)
    return model


SELECT = {"balanced_accuracy": "val_balanced_accuracy", "ranking": "val_ranking"}


def _better(metrics: dict, best: dict | None, select: str = "balanced_accuracy") -> bool:
    if best is None:
        return True
    key = SELECT[select]
    a, b = metrics.get(key, math.nan), best.get(key, math.nan)
    if select != "balanced_accuracy" and not (math.isnan(a) or math.isnan(b)) and a != b:
        return a > b
    a, b = metrics.get("val_balanced_accuracy", math.nan), best.get("val_balanced_accuracy", math.nan)
    if math.isnan(a) or math.isnan(b):
        return True  # no validation: the newest epoch is the best we know
    if a != b:
        return a > b
    return metrics.get("val_loss", math.inf) < best.get("val_loss", math.inf)


def _write_csv(path: Path, row: dict) -> None:
    new = not path.exists()
    with path.open("a", newline="") as fh:
        writer = csv.DictWriter(fh, fieldnames=CSV_FIELDS, extrasaction="ignore")
        if new:
            writer.writeheader()
        writer.writerow({k: (f"{v:.6g}" if isinstance(v, float) else v) for k, v in row.items()})


def _tensorboard(out: Path | None):
    if out is None:
        return None
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            from torch.utils.tensorboard import SummaryWriter
    except ImportError:
        return None
    return SummaryWriter(str(out / "tensorboard"))


def _validate(model, data: PreparedData, split: Split, settings, ctx, cfg, stop, workers: int = 0, dataset=None):
    """Metrics on the validation frames (or on ``dataset``: a move model's validation pairs,
    scored against the partners' labels)."""
    if len(split.val) == 0:
        return {}, None
    dataset = data.dataset(split.val) if dataset is None else dataset
    result = yield from predict(model, dataset, settings, ctx, batch_size=max(64, cfg.batch_size),
                                num_workers=workers, stop=stop, stage="validation")
    if result is None:
        return {}, None
    rows, p_good = result
    labels = dataset.labels_of(rows) if hasattr(dataset, "labels_of") else data.frames.label[rows]
    m = classification_metrics(labels, p_good)
    m["loss"] = m.pop("log_loss")
    return {"val_" + k: v for k, v in m.items() if isinstance(v, float)}, (rows, p_good)


@torch.no_grad()
def pair_ranking(model, data: PreparedData, rows, settings, seed: int, batch: int = 64, pairs=None) -> float:
    """How often the model ranks two moves from one image the way their labels do.

    For every anchor frame of ``rows`` two partners within the guidance bound are drawn
    from its recording (usdemo.model.pairs, no stays); where one leads to a good frame and
    the other to a bad one, the pair counts as ranked when the good one's log-odds is the
    higher. Two log-odds closer than FLAT_RATIO x their spread over these pairs (the
    resolution below which usdemo.model.sensitivity calls a model flat) are a tie and count
    half, so a model whose Q does not depend on the move scores 0.5 however its last digits
    fall. Demonstrations only: no phantom truth. Returns the share of ranked pairs (0.5:
    the model cannot tell the moves apart), NaN without such pairs. ``pairs``: the ranked
    MoveDataset those draws make, when the caller keeps it across epochs.
    """
    if len(rows) == 0 or getattr(model, "variant", None) == IMAGE_ONLY:
        return math.nan
    model.eval()
    ds = pairs if pairs is not None else data.pairs(rows, seed, stay=0.0, ranked=True)
    gaps, every = [], []
    for start in range(0, len(ds), batch):
        s, p, f, y, _a, p0, f0 = ds.__getitems__(np.arange(start, min(len(ds), start + batch)))
        s = settings.images(s)
        p, f, p0, f0 = (t.to(settings.device) for t in (p, f, p0, f0))
        with torch.no_grad(), settings.autocast():
            logits = model(s, p, f, p0, f0).float()  # a paper model ignores the state now
        z = (logits[:, 1] - logits[:, 0]).cpu()
        every.append(z)
        half = len(z) // 2
        ya, yb = y[:half], y[half:]
        differ = ya != yb
        gaps.append((torch.where(ya > yb, 1.0, -1.0) * (z[:half] - z[half:]))[differ])
    d = torch.cat(gaps) if gaps else torch.zeros(0)
    if not len(d):
        return math.nan
    resolution = FLAT_RATIO * float(torch.cat(every).std()) if sum(map(len, every)) > 1 else 0.0
    ranked = float((d > resolution).sum()) + 0.5 * float((d.abs() <= resolution).sum())
    return ranked / len(d)


class _RunFolder:
    """What a run writes (main process only): checkpoints, metrics.csv, TensorBoard, JSON."""

    def __init__(self, out: Path | None, ctx, cfg: TrainConfig, split_info: dict):
        self.out = out if ctx.is_main else None
        self.cfg = cfg
        self.best = self.last = None
        self.writer = None
        if out is not None and not cfg.resume and (out / "last.pt").exists():
            raise ConfigError(f"{out} already holds a run (last.pt): continue it with --resume {out / 'last.pt'}, "
                              "or choose another --out")
        if out is not None and cfg.resume and (out / "best.pt").exists():
            self.best = str(out / "best.pt")  # from before the resume
        if self.out is not None:
            self.out.mkdir(parents=True, exist_ok=True)
            (self.out / "config.json").write_text(json.dumps(cfg.to_dict(), indent=2))
            (self.out / "split.json").write_text(json.dumps(split_info, indent=2))
            self.writer = _tensorboard(self.out) if cfg.tensorboard else None

    def save(self, state: dict, row: dict, is_best: bool) -> None:
        if self.out is None:
            return
        save_checkpoint(self.out / f"epoch-{row['global_epoch']:03d}-{row['stage']}.pt", state)
        prune_epoch_checkpoints(self.out, self.cfg.keep_epochs)
        self.last = str(save_checkpoint(self.out / "last.pt", state))
        if is_best:
            self.best = str(save_checkpoint(self.out / "best.pt", state))
        _write_csv(self.out / "metrics.csv", row)
        if self.writer is not None:
            for k, v in row.items():
                if isinstance(v, float):
                    self.writer.add_scalar(f"{row['stage']}/{k}", v, row["global_epoch"])

    def write_report(self, result_report: dict) -> None:
        if self.out is not None:
            (self.out / "report.json").write_text(json.dumps(jsonable(result_report), indent=2))

    def close(self) -> None:
        if self.writer is not None:
            self.writer.close()


def _start_stage(cfg, si, stage, variant, norm, warm_state, device, settings, resume_ckpt):
    """The stage's model and optimizer, restored from ``resume_ckpt`` when it is this stage's."""
    if resume_ckpt is not None:  # its weights replace any initialization: skip reading other files
        cfg, warm_state = cfg.replace(pretrained=None, init_from=None), None
    model = _build_stage_model(cfg, stage, variant, si, norm, warm_state, device)
    if settings.channels_last:
        model = model.to(memory_format=torch.channels_last)
    optimizer = make_optimizer(model, cfg)
    if resume_ckpt is not None:
        model.load_state_dict(resume_ckpt["model"])
        optimizer.load_state_dict(resume_ckpt["optimizer"])
        if settings.scaler is not None and resume_ckpt.get("scaler"):
            settings.scaler.load_state_dict(resume_ckpt["scaler"])
    return model, optimizer


def _final_report(folder: _RunFolder, data, split, settings, cfg, device):
    """The chosen (best.pt) model scored on the validation set and, once, on the test
    set, by the main process alone. Returns (report, test scores)."""
    if folder.best is None or not (len(split.val) or len(split.test)):
        return {}, None
    final = model_from_checkpoint(load_checkpoint(folder.best), folder.best).to(device)
    result, test_scores = {}, None
    if len(split.val):
        _, scored = yield from _validate(final, data, split, settings, distributed.DistContext(), cfg, None)
        result = scored_report(data.frames, *scored)
    if len(split.test):
        test_split = dataclasses.replace(split, val=split.test)
        _, test_scores = yield from _validate(final, data, test_split, settings, distributed.DistContext(), cfg, None)
        result["test"] = scored_report(data.frames, *test_scores)
    if getattr(final, "moves", False):
        # a move model also scored on moves: pairs within the bound on the same frames, the partners' labels
        for key, rows in (("pairs", split.val), ("test_pairs", split.test)):
            if len(rows):
                pairs = data.pairs(rows, cfg.seed + 1, cfg.stay_fraction)
                part = dataclasses.replace(split, val=rows)
                metrics, _ = yield from _validate(final, data, part, settings, distributed.DistContext(), cfg, None,
                                                  dataset=pairs)
                result[key] = {k[len("val_"):]: v for k, v in metrics.items()}
    result["leaky"] = split.leaky
    folder.write_report(result)
    return result, test_scores


def _record_sensitivity(folder: _RunFolder, data: PreparedData, split: Split, cfg: TrainConfig, device,
                        report: dict, max_frames: int = 2000) -> dict:
    """The chosen model's pose/force sensitivity (usdemo.model.sensitivity) on the validation
    frames (the training frames when there are none), kept in best.pt and report.json."""
    if folder.best is None:
        return {}
    ckpt = load_checkpoint(folder.best)
    if ckpt["architecture"]["variant"] == IMAGE_ONLY:
        return {}
    on, rows = ("validation frames", split.val) if len(split.val) else ("training frames", split.train)
    figure = sensitivity_on_rows(model_from_checkpoint(ckpt, folder.best).to(device), data, rows, on, cfg.seed, max_frames)
    ckpt["sensitivity"] = figure
    save_checkpoint(folder.best, {k: v for k, v in ckpt.items() if k not in ("format", "format_version")})
    report["sensitivity"] = figure
    folder.write_report(report)
    return figure


def _checkpoint(model, optimizer, settings, cfg, ctx, frames, norm, split_info, variant, stage, epoch, global_epoch,
                best, row) -> dict:
    return {
        "model": model.state_dict(), "optimizer": optimizer.state_dict(),
        "scaler": settings.scaler.state_dict() if settings.scaler is not None else None,
        "epoch": epoch, "stage": stage, "global_epoch": global_epoch, "variant": variant,
        "config": cfg.to_dict(), "normalization": norm.to_dict(),
        "architecture": {"variant": variant, "backbone": cfg.backbone,
                         "image_size": cfg.input_size, "dropout": cfg.dropout,
                         "objective": getattr(model, "objective", "paper")},
        "split": split_info, "data_fingerprint": frames.fingerprint(), "world_size": ctx.world_size,
        "best": best, "metrics": row,
    }


def _start_candidate(model, optimizer, data, split, settings, ctx, cfg, workers, folder, frames, norm, split_info,
                     variant, global_epoch, stage, train_accuracy=math.nan, val_set=None, rank_set=None):
    """Score the stage's starting model on validation and keep it as the first best (epoch 0);
    ``train_accuracy`` is the one measured when that model was trained."""
    val, _ = yield from _validate(model, data, split, settings, ctx, cfg, None, workers, val_set)
    if not val:
        return None
    if variant != IMAGE_ONLY:
        val["val_ranking"] = pair_ranking(model, data, split.val, settings, cfg.seed + 2, pairs=rank_set)
    row = {"global_epoch": global_epoch, "stage": stage, "epoch": 0, "train_loss": math.nan,
           "train_accuracy": float(train_accuracy), "lr": optimizer.param_groups[0]["lr"], "seconds": 0.0, "samples_per_s": math.nan,
           **val}
    if folder.out is not None:
        state = _checkpoint(model, optimizer, settings, cfg, ctx, frames, norm, split_info, variant, stage, 0,
                            global_epoch, dict(row), row)
        folder.best = str(save_checkpoint(folder.out / "best.pt", state))
    yield Progress("eval", stage, 0, cfg.epochs, metrics=row,
                   message="the starting model scored on validation (epoch 0, a checkpoint it may keep)")
    return dict(row)


def fit(config: TrainConfig, stop=None, prepared: PreparedData | None = None, opener=None):
    """Train a quality model. Yields :class:`Progress`; the last event carries a :class:`FitResult`.

    ``stop`` (callable or threading.Event) ends the job after the current step; the
    unfinished epoch is discarded and ``last.pt`` holds the last finished one. To
    continue a run, pass :func:`resume_config`'s configuration.
    """
    cfg, resume_ckpt = (_resumed(config) if config.resume else (config, None))
    cfg.validated()
    ctx = distributed.init_from_env(select_device(cfg.device).type)
    folder = None
    try:
        device = select_device(cfg.device, ctx)
        set_cpu_threads(cfg.threads, ctx, device)
        data = prepared if prepared is not None else (yield from prepare_data(cfg, opener=opener))
        if data.store.size != cfg.input_size:
            raise ConfigError(f"the prepared frames are {data.store.size}px, the model needs {cfg.input_size}px")
        if cfg.force_reference:
            data = data.with_force_reference()
        frames = data.frames
        split = make_split(frames.subject, cfg.split, cfg.val_subject, cfg.val_fraction, cfg.seed, cfg.test_subjects)
        split_info = split.describe(frames.subject)
        if resume_ckpt is not None and resume_ckpt.get("data_fingerprint") != frames.fingerprint():
            raise CheckpointError(f"{cfg.resume} was trained on other data or labels: resume needs the same DATA")
        norm = (Normalization.from_dict(resume_ckpt["normalization"]) if resume_ckpt is not None
                else Normalization.fit(frames.pose[split.train], frames.wrench[split.train]))
        folder = _RunFolder(Path(cfg.out) if cfg.out else None, ctx, cfg, split_info)
        settings = StepSettings.for_device(device, cfg.amp, cfg.augment)
        workers = default_workers(device, ctx) if cfg.num_workers is None else cfg.num_workers
        stages = _stages(cfg)
        start_stage, start_epoch, best, warm_state, last_row = 0, 0, None, None, {}
        if resume_ckpt is not None:
            names = [s[0] for s in stages]
            if resume_ckpt.get("stage") not in names:
                raise CheckpointError(f"{cfg.resume} is from a stage this configuration does not run")
            start_stage, start_epoch = names.index(resume_ckpt["stage"]), int(resume_ckpt["epoch"])
            best, last_row = resume_ckpt.get("best"), dict(resume_ckpt.get("metrics") or {})
        train_set = data.dataset(split.train)
        class_weights = None
        if cfg.class_weight == "balanced":
            share = np.bincount(frames.label[split.train], minlength=2) / max(1, len(split.train))
            class_weights = torch.as_tensor(np.where(share > 0, 0.5 / np.maximum(share, 1e-12), 0.0),
                                            dtype=torch.float32, device=device)
        global_epoch = sum(n for _, _, n in stages[:start_stage]) + start_epoch
        for si, (stage, variant, n_epochs) in enumerate(stages):
            if si < start_stage:
                continue
            restore = resume_ckpt if (resume_ckpt is not None and si == start_stage) else None
            if restore is not None and restore["stage"] == "warm" and start_epoch >= n_epochs:
                warm_state = restore["model"]  # the warm start had finished: go on to the joint stage
                continue
            model, optimizer = _start_stage(cfg, si, stage, variant, norm, warm_state, device, settings, restore)
            first = start_epoch if restore is not None else 0
            moves = bool(getattr(model, "moves", False))
            stage_train = (data.pairs(split.train, cfg.seed, cfg.stay_fraction, cfg.objective == "move-rank")
                           if moves else train_set)
            stage_val = data.pairs(split.val, cfg.seed + 1, cfg.stay_fraction) if moves and len(split.val) else None
            # the validation pairs that move ranking scores: drawn once a stage, not every epoch
            rank_set = (data.pairs(split.val, cfg.seed + 2, stay=0.0, ranked=True)
                        if variant != IMAGE_ONLY and len(split.val) else None)
            if restore is None:
                best = None
            train_model = model
            if ctx.enabled:
                train_model = torch.nn.parallel.DistributedDataParallel(
                    model, device_ids=[device.index] if device.type == "cuda" else None)
            sampler = DistributedSampler(stage_train, num_replicas=ctx.world_size, rank=ctx.rank,
                                         shuffle=True, seed=cfg.seed + 1000 * si, drop_last=False)
            # (a ranked batch holds two moves per image: the images are encoded once, the head runs on both)
            loader = make_loader(stage_train, cfg.batch_size, sampler, workers, pin_memory=device.type == "cuda")
            if (restore is None and si == len(stages) - 1 and cfg.start_candidate and stage == "joint"
                    and (warm_state is not None or cfg.init_from)):
                # epoch 0 of the last stage (the warm start itself) is a checkpoint validation may choose:
                # a second stage that only hurts falls back on where it began
                start_train = (last_row if warm_state is not None
                               else (load_checkpoint(cfg.init_from).get("metrics") or {})).get("train_accuracy", math.nan)
                best = yield from _start_candidate(model, optimizer, data, split, settings, ctx, cfg, workers, folder,
                                                   frames, norm, split_info, variant, global_epoch, stage, start_train,
                                                   stage_val, rank_set)
            since_best = 0
            for epoch in range(first, n_epochs):
                if (cfg.patience and si == len(stages) - 1 and best is not None and since_best >= cfg.patience):
                    yield Progress("status", stage, epoch, n_epochs,
                                   message=f"early stop after epoch {epoch}: no better validation for {cfg.patience} "
                                           f"epoch(s) (best: epoch {best.get('epoch')})")
                    break
                sampler.set_epoch(epoch)
                if moves:
                    stage_train.set_epoch(epoch)
                torch.manual_seed(_seed(cfg.seed, si, epoch))
                gen = torch.Generator().manual_seed(_seed(cfg.seed, si, epoch) + ctx.rank)
                summary = yield from train_one_epoch(
                    train_model, loader, optimizer, settings, ctx, generator=gen, stop=stop,
                    max_steps=cfg.max_steps, stage=stage, epoch=epoch + 1, epochs=n_epochs,
                    rank_weight=cfg.rank_weight if cfg.objective == "move-rank" else 0.0, class_weights=class_weights)
                if summary["stopped"]:
                    result = FitResult(cfg.out, folder.best, folder.last, -1, best or {}, {}, split_info, True, last_row)
                    yield Progress("stopped", stage, epoch + 1, n_epochs, result=result,
                                   message="stopped; the unfinished epoch was discarded")
                    return result
                val, _ = yield from _validate(model, data, split, settings, ctx, cfg, None, workers, stage_val)
                if val and variant != IMAGE_ONLY:
                    val["val_ranking"] = pair_ranking(model, data, split.val, settings, cfg.seed + 2, pairs=rank_set)
                global_epoch += 1
                last_row = {"global_epoch": global_epoch, "stage": stage, "epoch": epoch + 1,
                            "train_loss": summary["loss"], "train_accuracy": summary["accuracy"],
                            "train_samples": summary["samples"], "lr": optimizer.param_groups[0]["lr"],
                            "seconds": summary["seconds"], "samples_per_s": summary["samples_per_s"], **val}
                is_best = si == len(stages) - 1 and _better(last_row, best, cfg.select)
                since_best = 0 if is_best else since_best + 1
                if is_best:
                    best = dict(last_row)
                folder.save(_checkpoint(model, optimizer, settings, cfg, ctx, frames, norm, split_info, variant, stage,
                                        epoch + 1, global_epoch, best, last_row), last_row, is_best)
                ctx.barrier()
                yield Progress("epoch", stage, epoch + 1, n_epochs, loss=summary["loss"], metrics=last_row)
            if stage == "warm":
                warm_state = {k: v.detach().clone() for k, v in model.state_dict().items()}
        result_report, test_scores = ((yield from _final_report(folder, data, split, settings, cfg, device))
                                      if ctx.is_main else ({}, None))
        figure = _record_sensitivity(folder, data, split, cfg, device, result_report) if ctx.is_main else {}
        if ctx.is_main and cfg.out:  # guidance's feasible sets D_P, D_F: training subjects only
            write_for_run(cfg.out, frames, split.train)
        ctx.barrier()
        if folder.best is None and cfg.out and (Path(cfg.out) / "best.pt").exists():
            folder.best = str(Path(cfg.out) / "best.pt")  # written by rank 0
        result = FitResult(cfg.out, folder.best, folder.last, int(best["global_epoch"]) if best else -1,
                           best or {}, result_report, split_info, last_metrics=last_row,
                           test_report=result_report.get("test", {}), test_scores=test_scores, sensitivity=figure)
        yield Progress("done", message="training finished", metrics=best or {}, result=result)
        return result
    finally:
        if folder is not None:
            folder.close()
        ctx.shutdown()
