"""The training configuration: one dataclass, the paper's recipe as its defaults."""

from __future__ import annotations

import dataclasses
from typing import Any

from usdemo.errors import ConfigError
from usdemo.model.data import LABEL_SOURCES
from usdemo.model.pairs import RANK_WEIGHT, STAY_FRACTION
from usdemo.model.network import BACKBONES, IMAGE_ONLY, MOVE_INPUTS, OBJECTIVES, VARIANTS, backbone
from usdemo.model.splits import SPLITS


@dataclasses.dataclass
class TrainConfig:
    data: list[str] = dataclasses.field(default_factory=list)  # recordings and/or study folders
    out: str | None = None  # run folder: best.pt, last.pt, epoch-NNN.pt, metrics.csv
    variant: str = "net4"
    # What the joint model learns (usdemo.model.network.OBJECTIVES): "paper" (S, P, F) -> y, or
    # "move" / "move-rank": from the image and state now, the label after a move within the bound.
    objective: str = "paper"
    stay_fraction: float = STAY_FRACTION  # move objectives: share of pairs that do not move (the frame's own label)
    # "balanced": the loss weighs each class by the inverse of its share of the training frames, so a
    # probability of 0.5 is the even-odds threshold even where good frames are rare (the paper: "none")
    class_weight: str = "none"
    rank_weight: float = RANK_WEIGHT  # move-rank: weight of the ranking loss beside the per-pair label
    backbone: str = "vgg16"
    image_size: int | None = None  # None: the backbone's (224 for VGG-16, 64 for small)
    epochs: int = 20  # joint stage (paper: 20)
    warm_start_epochs: int | None = None  # image-only stage; None: same as epochs
    batch_size: int = 20  # per process (torchrun convention)
    lr: float = 1e-3
    # The pose/force MLP(s) and the head train at lr * branch_lr_scale (the encoder at lr), and the
    # head's pose/force columns start as that layer's default init * branch_init (0: zeros, the old
    # scheme, under which the branch never trained; docs/model.md "The pose/force branch").
    branch_lr_scale: float = 10.0
    branch_init: float = 0.1
    momentum: float = 0.9  # the paper says SGD without a momentum value; 0.9 is VGG's own
    weight_decay: float = 0.0
    dropout: float = 0.5
    pretrained: str | None = None  # torchvision VGG weights file (local path; nothing is downloaded)
    init_from: str | None = None  # an image-only checkpoint to start the joint stage from
    start_candidate: bool = True  # the joint stage's starting model (epoch 0) may be chosen as best
    labels: str = "auto"  # the annotators' merged votes if present, else the phantom's truth
    split: str = "subject"
    val_subject: str | None = None  # one subject, or several comma-separated: choose the checkpoint
    test_subjects: str | None = None  # comma-separated subjects held out and reported once, at the end
    force_reference: bool = False  # add Fz / the recording's causal force reference as a force input
    val_fraction: float = 0.2  # random split only
    device: str = "auto"
    seed: int = 0
    num_workers: int | None = None  # DataLoader workers for lazily read frames; None: 0 on a CPU, several on a GPU
    cache: str = "auto"  # "auto" (if it fits cache_mb), "yes", "no"
    cache_mb: int = 2048
    augment: bool = True
    amp: bool = True  # CUDA only
    threads: int | None = None  # CPU threads per process; None: cores / processes
    keep_epochs: int = 5  # newest per-epoch checkpoints kept; 0 keeps all
    tensorboard: bool = True  # when the tensorboard package is installed
    resume: str | None = None
    max_steps: int | None = None  # per epoch; for smoke tests and benchmarks
    # which validation figure chooses best.pt: "ranking" (default): how often two moves from one image are ranked
    # as their labels are (usdemo.model.train.pair_ranking), then balanced accuracy; or "balanced_accuracy" (then
    # the loss). Chosen on balanced accuracy, checkpoints whose Q ignores pose and force win (docs/model.md, Pair
    # ranking). A model without the branch (image only) has no ranking: balanced accuracy chooses.
    select: str = "ranking"
    patience: int | None = None  # early stopping: end the last stage after this many epochs without a better validation

    @property
    def input_size(self) -> int:
        return self.image_size or backbone(self.backbone).image_size

    @property
    def warm_epochs(self) -> int:
        if self.init_from:
            return 0
        return self.epochs if self.warm_start_epochs is None else self.warm_start_epochs

    def validated(self) -> TrainConfig:
        if self.variant not in VARIANTS + (IMAGE_ONLY,):
            raise ConfigError(f"unknown variant {self.variant!r}: choose one of {', '.join(VARIANTS)}")
        if self.backbone not in BACKBONES:
            raise ConfigError(f"unknown backbone {self.backbone!r}: choose one of {', '.join(BACKBONES)}")
        if self.labels not in LABEL_SOURCES:
            raise ConfigError(f"unknown label source {self.labels!r}: choose one of {', '.join(LABEL_SOURCES)}")
        if self.objective not in OBJECTIVES:
            raise ConfigError(f"unknown objective {self.objective!r}: choose one of {', '.join(OBJECTIVES)}")
        if self.objective in MOVE_INPUTS and self.force_reference:
            raise ConfigError(f"objective {self.objective} scores moves of the 6-axis wrench: it takes no force reference "
                              "(drop --force-reference)")
        if self.select not in ("balanced_accuracy", "ranking"):
            raise ConfigError(f"select must be balanced_accuracy or ranking, not {self.select!r}")
        if self.class_weight not in ("none", "balanced"):
            raise ConfigError(f"class_weight must be none or balanced, not {self.class_weight!r}")
        if self.split not in SPLITS:
            raise ConfigError(f"unknown split {self.split!r}: choose one of {', '.join(SPLITS)}")
        if self.cache not in ("auto", "yes", "no"):
            raise ConfigError(f"cache must be auto, yes or no, not {self.cache!r}")
        checks = [
            (self.epochs >= 0, f"epochs must be >= 0, got {self.epochs}"),
            (self.warm_epochs >= 0, f"warm_start_epochs must be >= 0, got {self.warm_start_epochs}"),
            (self.epochs + self.warm_epochs > 0, "nothing to train: epochs and warm_start_epochs are both 0"),
            (self.batch_size >= 1, f"batch size must be >= 1, got {self.batch_size}"),
            (self.lr > 0, f"learning rate must be > 0, got {self.lr}"),
            (self.branch_lr_scale > 0, f"branch_lr_scale must be > 0, got {self.branch_lr_scale}"),
            (self.branch_init >= 0, f"branch_init must be >= 0, got {self.branch_init}"),
            (0.0 <= self.dropout < 1.0, f"dropout must be in [0, 1), got {self.dropout}"),
            (self.num_workers is None or self.num_workers >= 0, f"num_workers must be >= 0, got {self.num_workers}"),
            (self.input_size % 32 == 0 and self.input_size >= 32, f"image size must be a multiple of 32 (VGG pools 5 times), got {self.input_size}"),
            (self.keep_epochs >= 0, f"keep_epochs must be >= 0, got {self.keep_epochs}"),
            (0.0 <= self.stay_fraction <= 1.0, f"stay_fraction must be in [0, 1], got {self.stay_fraction}"),
            (self.rank_weight >= 0, f"rank_weight must be >= 0, got {self.rank_weight}"),
            (self.patience is None or self.patience >= 1, f"patience must be >= 1 epoch, got {self.patience}"),
        ]
        for ok, message in checks:
            if not ok:
                raise ConfigError(message)
        if self.variant == IMAGE_ONLY and self.epochs and not self.init_from:
            raise ConfigError("variant 'image' is the warm-start classifier: train it with warm_start_epochs, epochs=0 "
                              "(or continue an image-only checkpoint with init_from and epochs)")
        return self

    def to_dict(self) -> dict[str, Any]:
        d = dataclasses.asdict(self)
        d["data"] = [str(p) for p in self.data]
        return d

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> TrainConfig:
        names = {f.name for f in dataclasses.fields(cls)}
        if "branch_lr_scale" not in d:  # saved before the branch had its own rate: it was trained with one
            d = {**d, "branch_lr_scale": 1.0, "branch_init": 0.0}
        return cls(**{k: v for k, v in d.items() if k in names})

    def replace(self, **changes) -> TrainConfig:
        return dataclasses.replace(self, **changes)


# What --resume may change; anything else comes from the checkpoint so the run continues exactly.
RESUME_OVERRIDES = ("out", "epochs", "device", "num_workers", "cache", "cache_mb", "threads", "keep_epochs", "tensorboard", "resume", "max_steps")
