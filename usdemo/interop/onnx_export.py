"""``usdemo export onnx``: the graph, and what it says about itself in ``metadata_props``.

:func:`export_model` first refuses a file that is no checkpoint at all, saying what it is
(a recording, a corrupt file), then writes the graph (:func:`usdemo.model.export.export_onnx`)
and these keys, so that whoever runs the model can prepare a frame exactly as training did
without asking anyone (docs/interop.md, Exporting ONNX, has the snippet):

- ``usdemo.variant``, ``usdemo.backbone``, ``usdemo.input_size`` (S: the image is S x S);
- ``usdemo.resize``: how a frame becomes S x S (OpenCV INTER_AREA, the whole picture
  stretched, not cropped; another resize moves p_good by a few hundredths);
- ``usdemo.normalisation``: what the caller does (RGB uint8 / 255, NCHW float32) and what
  the graph does itself (ImageNet mean and std, the pose and force normalisation);
- ``usdemo.inputs``, ``usdemo.outputs``, ``usdemo.objective`` (paper, move or move-rank: a
  move model also takes the state the image was taken at), ``usdemo.objective_meaning`` (what
  p_good means and how it was trained), ``usdemo.labels``, ``usdemo.software_version`` (that trained it) and
  ``usdemo.commit`` (the code that exported it).
"""

from __future__ import annotations

import subprocess
from pathlib import Path

import usdemo
from usdemo.errors import ConfigError
from usdemo.model.network import MOVE_INPUTS as MOVE_OBJECTIVES

PREFIX = "usdemo."
RESIZE = ("cv2.resize(frame_rgb, (S, S), interpolation=cv2.INTER_AREA): the whole picture as captured, "
          "stretched to S x S (not cropped, aspect ratio not kept)")
NORMALISATION = ("caller: RGB uint8 -> float32 / 255 in [0, 1], layout (B, 3, S, S); inside the graph: ImageNet "
                 "mean/std on the image, the training set's mean/std on pose and wrench")
INPUTS = "image (B,3,S,S) float32 RGB in [0,1]; pose (B,4) float32 quaternion w,x,y,z (either sign); wrench (B,6) float32 Fx Fy Fz N, Tx Ty Tz N*m, probe frame"
MOVE_INPUTS_TEXT = ("image (B,3,S,S) float32 RGB in [0,1], taken at the state now; pose (B,4) float32 quaternion w,x,y,z "
                    "(either sign) and wrench (B,6) float32 Fx Fy Fz N, Tx Ty Tz N*m of the candidate (where the probe would go); "
                    "pose_now (B,4) and wrench_now (B,6): the state the image was taken at; probe frame")
OUTPUTS = "logits (B,2) float32 [unacceptable, good]; p_good (B,) float32 = softmax(logits)[:, 1]"


def code_commit() -> str:
    """The git commit of the usdemo that runs (``+dirty`` with uncommitted changes), or why not."""
    root = Path(usdemo.__file__).resolve().parents[1]
    try:
        head = subprocess.run(["git", "rev-parse", "HEAD"], cwd=root, capture_output=True, text=True, check=True,
                              timeout=10).stdout.strip()
        dirty = subprocess.run(["git", "status", "--porcelain", "--untracked-files=no"], cwd=root, capture_output=True,
                               text=True, check=True, timeout=10).stdout.strip()
    except (OSError, subprocess.SubprocessError):
        return f"unknown (usdemo {usdemo.__version__} is not run from a git checkout)"
    return head + ("+dirty" if dirty else "")


def metadata_for(ckpt: dict) -> dict[str, str]:
    """The metadata_props of a model exported from checkpoint dict ``ckpt``."""
    arch, config = ckpt["architecture"], ckpt.get("config") or {}
    labels = str(config.get("labels", "unknown"))
    objective = str(arch.get("objective", "paper"))
    moves = objective in MOVE_OBJECTIVES
    return {
        "variant": str(arch["variant"]),
        "backbone": str(arch.get("backbone", "")),
        "input_size": str(int(arch["image_size"])),
        "resize": RESIZE,
        "normalisation": NORMALISATION,
        "inputs": MOVE_INPUTS_TEXT if moves else INPUTS,
        "outputs": OUTPUTS,
        "objective": objective,
        "objective_meaning": (
            ("p_good: the probability that the frame after moving the probe from (pose_now, wrench_now) to (pose, wrench) "
             "is labelled good (1) rather than unacceptable (0), from the image taken now; trained on pairs of frames of one "
             f"recording within the guidance bound with 2-class cross-entropy{' and a ranking loss between two moves of one image' if objective == 'move-rank' else ''} "
             f"on {labels} labels (train --objective {objective} --labels {labels})") if moves else
            ("p_good: the probability that the sonographers label the frame good (1) rather than "
             f"unacceptable (0) given image, pose and force; trained with 2-class cross-entropy on "
             f"{labels} labels (train --objective paper --labels {labels})")),
        "labels": labels,
        "software_version": str(ckpt.get("software_version", "")),
        "commit": code_commit(),
    }


def write_metadata(onnx_path, props: dict[str, str]) -> None:
    """Set ``usdemo.<key>`` metadata_props on the ONNX file (replacing ones of the same name)."""
    import onnx

    path = Path(onnx_path)
    model = onnx.load(str(path))
    keep = [p for p in model.metadata_props if not p.key.startswith(PREFIX)]
    del model.metadata_props[:]
    model.metadata_props.extend(keep)
    for key, value in props.items():
        entry = model.metadata_props.add()
        entry.key, entry.value = PREFIX + key, value
    model.producer_name, model.producer_version = "usdemo", usdemo.__version__
    tmp = path.with_name(path.name + ".part")
    onnx.save(model, str(tmp))
    tmp.replace(path)


def read_metadata(onnx_path) -> dict[str, str]:
    """The ``usdemo.*`` metadata_props of an ONNX file, without the prefix."""
    import onnx

    model = onnx.load(str(onnx_path), load_external_data=False)
    return {p.key[len(PREFIX):]: p.value for p in model.metadata_props if p.key.startswith(PREFIX)}


HDF5_MAGIC = b"\x89HDF\r\n\x1a\n"
ZIP_MAGIC = b"PK\x03\x04"  # torch.save's format since PyTorch 1.6
PICKLE_MAGIC = b"\x80"  # the legacy torch.save format and hand-made pickles (protocol >= 2)


def check_checkpoint_file(path) -> None:
    """One line saying what ``path`` is, where it cannot be a PyTorch checkpoint at all.

    Without this, a recording or a damaged file reaches torch's restricted unpickler,
    whose refusal reads as if the file were dangerous.
    """
    path = Path(path)
    if not path.is_file():
        return  # load_checkpoint says it does not exist
    with open(path, "rb") as fh:
        head = fh.read(8)
    if head.startswith(HDF5_MAGIC):
        raise ConfigError(f"{path} is an HDF5 file (a usdemo recording?), not a trained model: export onnx takes "
                          "a checkpoint such as RUN/best.pt from `usdemo train`")
    if not (head.startswith(ZIP_MAGIC) or head.startswith(PICKLE_MAGIC)):
        raise ConfigError(f"{path} is corrupt or not a PyTorch checkpoint (its first bytes are neither torch.save's "
                          "zip nor a pickle): export the run's best.pt again from its run folder")


def export_model(checkpoint, out, *, opset: int = 17, check: bool = True) -> dict:
    """Write ``out`` (.onnx) from ``checkpoint`` with its ``usdemo.*`` metadata; the export's result dict."""
    from usdemo.model.checkpoint import load_checkpoint
    from usdemo.model.export import export_onnx

    check_checkpoint_file(checkpoint)
    result = export_onnx(checkpoint, out, opset=opset, check=check)
    props = metadata_for(load_checkpoint(checkpoint))
    write_metadata(result["path"], props)
    result["metadata"] = props
    return result
