"""The paper's quality network: a VGG-16 image encoder and an MLP on (pose, force).

The convolutional layers are built exactly as torchvision builds VGG-16 (same module
indices under ``features``), so torchvision's ImageNet file loads them with strict key
matching (:func:`load_pretrained_features`). torchvision's ``classifier`` (fc6-fc8, 1000
ImageNet classes) is *not* used: the encoder ends in its own 128-d embedding layer, as
the paper's image branch does.

Inputs are what the rig measures, not pre-normalized tensors: the image as float RGB in
[0, 1], the IMU quaternion (w, x, y, z) in either sign, the wrench in N and N*m. The
network holds the ImageNet statistics and the training split's pose/force statistics as
buffers, so an exported or reloaded model cannot be fed with the wrong normalization.
"""

from __future__ import annotations

import dataclasses

import torch
from torch import nn

from usdemo.errors import ConfigError

VARIANTS = ("net1", "net2", "net3", "net4")
"""Net1: S+P, Net2: S+F, Net3: S with P and F in two parallel MLPs, Net4: S + concat(P,F)."""
IMAGE_ONLY = "image"
"""The image-only classifier of the warm-start stage."""

OBJECTIVES = ("paper", "move", "move-rank")
"""What the joint model learns (docs/model.md, "Objectives"):

- ``paper``: Deng et al.'s: (S_t, P_t, F_t) -> y_t, absolute pose and force;
- ``move``: from the image and state now, the label after a move: (S_t, P_t, F_t, P', F') -> y',
  trained on pairs of frames of one recording within the guidance bound; the branch sees the
  current state and the move (the probe-frame rotation vector of P_t^-1 P' and F' - F_t);
- ``move-rank``: ``move`` plus a ranking loss between two moves from the same image.
"""
MOVE_INPUTS = ("move", "move-rank")
ROTVEC_DIM = 3
# The move's features are scaled by the guidance bound (usdemo.guide.geometry.Bound's
# defaults, kept equal by a test): a move at the bound's edge has unit size.
MOVE_SCALE_RAD = 0.17453292519943295  # 10 deg
MOVE_SCALE_FORCE_N = 3.0
MOVE_SCALE_TORQUE_NM = 0.18

IMAGENET_MEAN = (0.485, 0.456, 0.406)
IMAGENET_STD = (0.229, 0.224, 0.225)
EMBED_DIM = 128
MLP_WIDTHS = (64, 128, 128, EMBED_DIM)  # four Linear layers: the paper's "4-layer MLP"
POSE_DIM, WRENCH_DIM = 4, 6

_VGG16_LAYOUT = (64, 64, "M", 128, 128, "M", 256, 256, 256, "M", 512, 512, 512, "M", 512, 512, 512, "M")


@dataclasses.dataclass(frozen=True)
class Backbone:
    """One image-encoder preset: the VGG-16 layout with its channel widths scaled."""

    name: str
    width_divisor: int
    batch_norm: bool
    image_size: int
    pool: int  # spatial size the last feature map is pooled to before the embedding

    @property
    def layout(self) -> tuple:
        return tuple(v if v == "M" else v // self.width_divisor for v in _VGG16_LAYOUT)

    @property
    def out_channels(self) -> int:
        return 512 // self.width_divisor


BACKBONES = {
    # torchvision's vgg16 / vgg16_bn layers; 224 input -> 7x7x512 feature map, as in torchvision.
    "vgg16": Backbone("vgg16", 1, False, 224, 7),
    "vgg16_bn": Backbone("vgg16_bn", 1, True, 224, 7),
    # Same 13 convolutions and 5 pools, 1/8 of the channels, 64x64 input: trains from
    # scratch on a laptop CPU (batch norm because there are no ImageNet weights for it).
    "small": Backbone("small", 8, True, 64, 2),
    # Twice the small preset's channels (1/4 of VGG-16's): the wider CPU network of the capacity curve.
    "medium": Backbone("medium", 4, True, 64, 2),
}


def backbone(name: str) -> Backbone:
    try:
        return BACKBONES[name]
    except KeyError:
        raise ConfigError(f"unknown backbone {name!r}: choose one of {', '.join(BACKBONES)}") from None


def make_features(preset: Backbone) -> nn.Sequential:
    """torchvision's ``vgg.make_layers``: identical module indices, hence identical keys."""
    layers: list[nn.Module] = []
    channels = 3
    for v in preset.layout:
        if v == "M":
            layers.append(nn.MaxPool2d(kernel_size=2, stride=2))
            continue
        layers.append(nn.Conv2d(channels, v, kernel_size=3, padding=1))
        if preset.batch_norm:
            layers.append(nn.BatchNorm2d(v))
        layers.append(nn.ReLU(inplace=True))
        channels = v
    return nn.Sequential(*layers)


def pooled_size(preset: Backbone, image_size: int | None) -> int:
    """The pooled map never upsamples: a 32 px input has a 1x1 map after five pools."""
    if image_size is None:
        return preset.pool
    return max(1, min(preset.pool, int(image_size) // 32))


class ImageEncoder(nn.Module):
    """VGG features -> pooled map -> 128-d image embedding."""

    def __init__(self, preset: Backbone, dropout: float = 0.5, image_size: int | None = None):
        super().__init__()
        self.preset = preset
        pool = pooled_size(preset, image_size)
        self.features = make_features(preset)
        self.avgpool = nn.AdaptiveAvgPool2d((pool, pool))
        self.embed = nn.Sequential(
            nn.Flatten(),
            nn.Dropout(dropout),
            nn.Linear(preset.out_channels * pool * pool, EMBED_DIM),
            nn.ReLU(inplace=True),
        )
        _init_like_torchvision(self)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.embed(self.avgpool(self.features(x)))


def mlp(in_dim: int) -> nn.Sequential:
    layers: list[nn.Module] = []
    for width in MLP_WIDTHS:
        layers += [nn.Linear(in_dim, width), nn.ReLU(inplace=True)]
        in_dim = width
    return nn.Sequential(*layers)


def _init_like_torchvision(module: nn.Module) -> None:
    # torchvision's VGG init; PyTorch's default (kaiming_uniform a=sqrt(5)) trains the
    # 13-conv stack from scratch much more slowly.
    for m in module.modules():
        if isinstance(m, nn.Conv2d):
            nn.init.kaiming_normal_(m.weight, mode="fan_out", nonlinearity="relu")
            nn.init.zeros_(m.bias)
        elif isinstance(m, nn.BatchNorm2d):
            nn.init.ones_(m.weight)
            nn.init.zeros_(m.bias)


class _Inputs(nn.Module):
    """Normalization every variant shares, stored as buffers (they travel in state_dict)."""

    def __init__(self, normalization=None):
        super().__init__()
        self.register_buffer("image_mean", torch.tensor(IMAGENET_MEAN).view(1, 3, 1, 1))
        self.register_buffer("image_std", torch.tensor(IMAGENET_STD).view(1, 3, 1, 1))
        self.register_buffer("pose_mean", torch.zeros(POSE_DIM))
        self.register_buffer("pose_std", torch.ones(POSE_DIM))
        # A model with the force reference takes one more force input (docs/model.md).
        self.wrench_dim = len(normalization.wrench_mean) if normalization is not None else WRENCH_DIM
        self.register_buffer("wrench_mean", torch.zeros(self.wrench_dim))
        self.register_buffer("wrench_std", torch.ones(self.wrench_dim))
        if normalization is not None:
            self.set_normalization(normalization)

    def set_normalization(self, normalization) -> None:
        for name in ("pose_mean", "pose_std", "wrench_mean", "wrench_std"):
            getattr(self, name).copy_(torch.as_tensor(getattr(normalization, name), dtype=torch.float32))

    def image(self, s: torch.Tensor) -> torch.Tensor:
        return (s - self.image_mean) / self.image_std

    def pose(self, p: torch.Tensor) -> torch.Tensor:
        # q and -q are one rotation: make w >= 0 here too, so callers cannot forget.
        p = torch.where(p[:, :1] < 0, -p, p)
        return (p - self.pose_mean) / self.pose_std

    def wrench(self, f: torch.Tensor) -> torch.Tensor:
        return (f - self.wrench_mean) / self.wrench_std


def canonical_quat(q: torch.Tensor) -> torch.Tensor:
    """(B, 4) wxyz, unit length, w >= 0."""
    q = q / q.norm(dim=1, keepdim=True).clamp_min(1e-12)
    return torch.where(q[:, :1] < 0, -q, q)


def relative_rotvec(q_now: torch.Tensor, q_next: torch.Tensor) -> torch.Tensor:
    """Probe-frame rotation vectors v with R_next = R_now * exp(v), (B, 3) radians.

    The quaternion conj(q_now) * q_next, made w >= 0, gives |v| = 2 asin(|xyz|) (asin, not
    atan2: it exports to ONNX as one operator).
    """
    a, b = canonical_quat(q_now), canonical_quat(q_next)
    w1, x1, y1, z1 = -a[:, 0], a[:, 1], a[:, 2], a[:, 3]  # -conj(a) == (-w, x, y, z): same rotation, sign fixed below
    w2, x2, y2, z2 = b[:, 0], b[:, 1], b[:, 2], b[:, 3]
    w = w1 * w2 - x1 * x2 - y1 * y2 - z1 * z2
    x = w1 * x2 + x1 * w2 + y1 * z2 - z1 * y2
    y = w1 * y2 - x1 * z2 + y1 * w2 + z1 * x2
    z = w1 * z2 + x1 * y2 - y1 * x2 + z1 * w2
    r = torch.stack([w, x, y, z], dim=1)
    r = torch.where(r[:, :1] < 0, -r, r)
    n = r[:, 1:].norm(dim=1, keepdim=True)
    scale = torch.where(n > 1e-7, 2.0 * torch.asin(n.clamp(max=1.0)) / n.clamp_min(1e-7), torch.full_like(n, 2.0))
    return r[:, 1:] * scale


def move_features(pose_now: torch.Tensor, wrench_now: torch.Tensor, pose_next: torch.Tensor,
                  wrench_next: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """The move from (P_t, F_t) to (P', F') as the branch sees it, each part scaled by the bound:
    (rotation vector / 10 deg (B, 3), (F' - F_t) / (3 N, 0.18 N*m) (B, W))."""
    rotvec = relative_rotvec(pose_now, pose_next) / MOVE_SCALE_RAD
    d = wrench_next - wrench_now
    scale = torch.ones(d.shape[1], dtype=d.dtype, device=d.device)
    scale[:3] = MOVE_SCALE_FORCE_N
    scale[3:6] = MOVE_SCALE_TORQUE_NM
    return rotvec, d / scale


def _classifier_head(in_dim: int, dropout: float) -> nn.Sequential:
    # concat -> FC -> 128-d task feature -> FC -> 2 classes (softmax lives in the loss).
    return nn.Sequential(
        nn.Linear(in_dim, EMBED_DIM), nn.ReLU(inplace=True), nn.Dropout(dropout), nn.Linear(EMBED_DIM, 2)
    )


class ImageClassifier(nn.Module):
    """Image-only good/bad classifier: the warm-start stage. Ignores pose and force."""

    variant = IMAGE_ONLY

    def __init__(self, backbone_name: str = "vgg16", dropout: float = 0.5, normalization=None, image_size: int | None = None):
        super().__init__()
        self.inputs = _Inputs(normalization)
        self.encoder = ImageEncoder(backbone(backbone_name), dropout, image_size)
        self.head = _classifier_head(EMBED_DIM, dropout)

    objective = "paper"
    moves = False

    def forward(self, image, pose=None, wrench=None, pose_now=None, wrench_now=None):
        return self.head(self.encoder(self.inputs.image(image)))


class QualityNet(nn.Module):
    """The multi-modal quality model, Net1-Net4. ``forward`` returns 2-class logits."""

    def __init__(self, variant: str = "net4", backbone_name: str = "vgg16", dropout: float = 0.5, normalization=None,
                 image_size: int | None = None, objective: str = "paper"):
        super().__init__()
        if variant not in VARIANTS:
            raise ConfigError(f"unknown variant {variant!r}: choose one of {', '.join(VARIANTS)}")
        if objective not in OBJECTIVES:
            raise ConfigError(f"unknown objective {objective!r}: choose one of {', '.join(OBJECTIVES)}")
        self.variant = variant
        self.objective = objective
        self.moves = objective in MOVE_INPUTS
        self.inputs = _Inputs(normalization)
        self.encoder = ImageEncoder(backbone(backbone_name), dropout, image_size)
        wrench_dim = self.inputs.wrench_dim
        # a move model's branch sees the state now and the move: twice the force inputs, a rotation vector more
        # (the target state as the paper's model sees it, the state now, the move between them)
        pose_dim = POSE_DIM + (POSE_DIM + ROTVEC_DIM if self.moves else 0)
        wrench_dim = wrench_dim * (3 if self.moves else 1)
        if variant == "net1":
            self.pose_mlp = mlp(pose_dim)
        elif variant == "net2":
            self.force_mlp = mlp(wrench_dim)
        elif variant == "net3":
            self.pose_mlp = mlp(pose_dim)
            self.force_mlp = mlp(wrench_dim)
        else:
            self.pose_force_mlp = mlp(pose_dim + wrench_dim)
        branches = 3 if variant == "net3" else 2
        self.head = _classifier_head(branches * EMBED_DIM, dropout)

    def embed_image(self, image: torch.Tensor) -> torch.Tensor:
        """(B,3,H,W) float RGB in [0,1] -> (B,128). Compute once, reuse for many (P,F)."""
        return self.encoder(self.inputs.image(image))

    def head_from_embedding(self, embedding: torch.Tensor, pose: torch.Tensor, wrench: torch.Tensor,
                            pose_now: torch.Tensor | None = None, wrench_now: torch.Tensor | None = None) -> torch.Tensor:
        """Logits for K (pose, wrench) candidates. ``embedding`` is (K,128) or (1,128).

        A move model (``objective`` move or move-rank) also takes the state the image was taken
        at, ``pose_now`` and ``wrench_now`` ((K, .) or (1, .)); without them the move is zero
        (the candidate is where the probe is: the frame's own quality). A paper model ignores them.
        """
        if embedding.shape[0] == 1 and pose.shape[0] != 1:
            embedding = embedding.expand(pose.shape[0], -1)
        elif embedding.shape[0] != pose.shape[0]:  # k moves per image, laid out as k blocks of the batch
            embedding = embedding.repeat(pose.shape[0] // embedding.shape[0], 1)
        if self.moves:
            pose_now = pose if pose_now is None else pose_now.expand(pose.shape[0], -1)
            wrench_now = wrench if wrench_now is None else wrench_now.expand(wrench.shape[0], -1)
            rotvec, dwrench = move_features(pose_now, wrench_now, pose, wrench)
            p = torch.cat([self.inputs.pose(pose), self.inputs.pose(pose_now), rotvec], dim=1)
            f = torch.cat([self.inputs.wrench(wrench), self.inputs.wrench(wrench_now), dwrench], dim=1)
        else:
            p, f = self.inputs.pose(pose), self.inputs.wrench(wrench)
        if self.variant == "net1":
            parts = [embedding, self.pose_mlp(p)]
        elif self.variant == "net2":
            parts = [embedding, self.force_mlp(f)]
        elif self.variant == "net3":
            parts = [embedding, self.pose_mlp(p), self.force_mlp(f)]
        else:
            parts = [embedding, self.pose_force_mlp(torch.cat([p, f], dim=1))]
        return self.head(torch.cat(parts, dim=1))

    def forward(self, image, pose, wrench, pose_now=None, wrench_now=None):
        return self.head_from_embedding(self.embed_image(image), pose, wrench, pose_now, wrench_now)


def build_model(variant: str, backbone_name: str, dropout: float = 0.5, normalization=None,
                image_size: int | None = None, objective: str = "paper") -> nn.Module:
    """``image_size`` None means the backbone's own input size."""
    if variant == IMAGE_ONLY:
        return ImageClassifier(backbone_name, dropout, normalization, image_size)
    return QualityNet(variant, backbone_name, dropout, normalization, image_size, objective)


def load_pretrained_features(model: nn.Module, state_dict: dict, source: str = "the weights file") -> int:
    """Copy torchvision VGG ``features.*`` weights into ``model.encoder.features``, strictly.

    Every convolution (and batch norm) must be present with torchvision's name and shape;
    keys outside ``features.`` (torchvision's ``classifier.*``) are ignored because the
    paper's 128-d embedding replaces fc6-fc8. Returns the number of tensors loaded.
    """
    if not isinstance(state_dict, dict):
        raise ConfigError(f"{source} is not a state_dict: expected torchvision's VGG weights file (e.g. vgg16-397923af.pth)")
    features = {k[len("features."):]: v for k, v in state_dict.items() if isinstance(k, str) and k.startswith("features.")}
    if not features:
        raise ConfigError(f"{source} has no 'features.*' keys: expected torchvision's VGG-16 weights (vgg16-397923af.pth or vgg16_bn-6c64b313.pth)")
    target = model.encoder.features
    expected = target.state_dict()
    missing = [k for k in expected if k not in features and not k.endswith("num_batches_tracked")]
    unexpected = [k for k in features if k not in expected]
    name = model.encoder.preset.name
    if missing or unexpected:
        hint = " (a vgg16_bn file needs --backbone vgg16_bn, and the reverse)" if missing and unexpected else ""
        raise ConfigError(
            f"{source} does not match the {name} backbone{hint}: "
            f"{len(missing)} missing key(s) {missing[:3]}, {len(unexpected)} unexpected {unexpected[:3]}"
        )
    wrong = [k for k, v in features.items() if tuple(v.shape) != tuple(expected[k].shape)]
    if wrong:
        k = wrong[0]
        raise ConfigError(
            f"{source} does not fit the {name} backbone: {k} is {tuple(features[k].shape)}, "
            f"expected {tuple(expected[k].shape)} (ImageNet weights exist only for vgg16 and vgg16_bn)"
        )
    target.load_state_dict(features, strict=True)
    return len(features)
