"""Export a trained model to ONNX (``usdemo export``), for porting to a robot controller.

The graph takes what the rig measures, exactly as :class:`QualityNet` does:
``image`` float32 (B,3,H,W) RGB in [0,1], ``pose`` (B,4) quaternion w,x,y,z (either
sign), ``wrench`` (B,6) N and N*m, and for a move model (objective move, move-rank) also
``pose_now`` and ``wrench_now``, the state the image was taken at; it returns ``logits``
(B,2) and ``p_good`` (B,).
ImageNet and pose/force normalization are inside the graph.
"""

from __future__ import annotations

import importlib.util
import inspect
import warnings
from pathlib import Path

import numpy as np
import torch

from usdemo.errors import ConfigError
from usdemo.model.checkpoint import load_model

INPUT_NAMES = ("image", "pose", "wrench")
OUTPUT_NAMES = ("logits", "p_good")


MOVE_INPUT_NAMES = INPUT_NAMES + ("pose_now", "wrench_now")  # a move model: the state the image was taken at


class _WithProbability(torch.nn.Module):
    def __init__(self, model):
        super().__init__()
        self.model = model

    def forward(self, image, pose, wrench, *now):
        logits = self.model(image, pose, wrench, *now)
        return logits, torch.softmax(logits, dim=1)[:, 1]


def input_names(model) -> tuple[str, ...]:
    return MOVE_INPUT_NAMES if getattr(model, "moves", False) else INPUT_NAMES


def example_inputs(image_size: int, batch: int = 2, seed: int = 0, moves: bool = False):
    g = torch.Generator().manual_seed(seed)
    image = torch.rand((batch, 3, image_size, image_size), generator=g)
    pose = torch.nn.functional.normalize(torch.randn((batch, 4), generator=g), dim=1)
    wrench = torch.randn((batch, 6), generator=g) * 3.0
    if not moves:
        return image, pose, wrench
    # the state now: a few degrees and newtons away from the candidate
    pose_now = torch.nn.functional.normalize(pose + 0.05 * torch.randn((batch, 4), generator=g), dim=1)
    wrench_now = wrench + torch.randn((batch, 6), generator=g)
    return image, pose, wrench, pose_now, wrench_now


def _check_poolable(model, image_size: int) -> None:
    feature = image_size // 32
    pool = model.encoder.avgpool.output_size[0]
    if feature % pool:
        raise ConfigError(
            f"ONNX cannot express adaptive pooling of a {feature}x{feature} map to {pool}x{pool}: "
            f"export a model trained at an image size that is a multiple of {32 * pool}"
        )


def export_onnx(checkpoint, out, opset: int = 17, check: bool = True) -> dict:
    """Write ``out`` (.onnx); with ``check``, compare to PyTorch through onnxruntime when installed."""
    if importlib.util.find_spec("onnx") is None:
        raise ConfigError("ONNX export needs the optional extra: pip install 'usdemo[onnx]'")
    model, ckpt = load_model(checkpoint)
    size = int(ckpt["architecture"]["image_size"])
    _check_poolable(model, size)
    wrapped = _WithProbability(model).eval()
    moves = bool(getattr(model, "moves", False))
    names = input_names(model)
    inputs = example_inputs(size, moves=moves)
    out = Path(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    dynamic = {name: {0: "batch"} for name in names + OUTPUT_NAMES}
    with warnings.catch_warnings():
        # torch >= 2.9 prefers its torch.export-based exporter, which needs the extra
        # package onnxscript; the TorchScript exporter is still shipped and gives the
        # same graph for this network, so its deprecation notice is not the user's concern.
        warnings.simplefilter("ignore")
        kwargs = {"dynamo": False} if "dynamo" in inspect.signature(torch.onnx.export).parameters else {}
        torch.onnx.export(wrapped, inputs, str(out), input_names=list(names), output_names=list(OUTPUT_NAMES),
                          dynamic_axes=dynamic, opset_version=opset, **kwargs)
    result = {"path": str(out), "image_size": size, "variant": ckpt["architecture"]["variant"],
              "opset": opset, "max_abs_diff": None}
    if check and importlib.util.find_spec("onnxruntime") is not None:
        result["max_abs_diff"] = compare_with_onnxruntime(wrapped, out, example_inputs(size, batch=5, seed=1, moves=moves))
    return result


def compare_with_onnxruntime(model, onnx_path, inputs) -> float:
    """Largest |logit difference| between PyTorch and onnxruntime on ``inputs``."""
    import onnxruntime

    session = onnxruntime.InferenceSession(str(onnx_path), providers=["CPUExecutionProvider"])
    feeds = {name: t.numpy() for name, t in zip(MOVE_INPUT_NAMES, inputs)}
    got = session.run(list(OUTPUT_NAMES), feeds)
    with torch.no_grad():
        want = [t.numpy() for t in model(*inputs)]
    return float(max(np.max(np.abs(g - w)) for g, w in zip(got, want)))
