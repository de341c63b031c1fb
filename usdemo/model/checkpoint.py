"""The checkpoint: one dict, loaded only with ``torch.load(weights_only=True)``.

``{format, format_version, software_version, model, optimizer, scaler, epoch, stage,
variant, config, normalization, architecture, split, data_fingerprint, best, metrics}``, and in
best.pt ``sensitivity`` (usdemo.model.sensitivity's figure, added when training ends):
tensors, plain containers, strings and numbers only, so the restricted unpickler loads
it and a file that needs arbitrary code (a pickled custom class) is refused.
"""

from __future__ import annotations

import os
import pickle
import warnings
import zipfile
from pathlib import Path

import torch

from usdemo import __version__
from usdemo.errors import UsdemoError
from usdemo.model.data import Normalization
from usdemo.model.network import IMAGE_ONLY, build_model

FORMAT = "usdemo.quality-model"
FORMAT_VERSION = 1
REQUIRED = ("model", "optimizer", "epoch", "config", "normalization", "variant", "software_version", "architecture")


class CheckpointError(UsdemoError):
    """A checkpoint is missing, unsafe, not usdemo's, or does not fit."""


def save_checkpoint(path: str | Path, state: dict) -> Path:
    """Write atomically (temp file + rename): a crash mid-write never leaves a torn best.pt."""
    path = Path(path)
    payload = {"format": FORMAT, "format_version": FORMAT_VERSION, "software_version": __version__, **state}
    missing = [k for k in REQUIRED if k not in payload]
    if missing:
        raise ValueError(f"checkpoint state lacks {missing}")
    tmp = path.with_name(path.name + ".tmp")
    torch.save(payload, tmp)
    os.replace(tmp, path)
    return path


def load_checkpoint(path: str | Path) -> dict:
    path = Path(path)
    if not path.is_file():
        raise CheckpointError(f"checkpoint {path} does not exist")
    try:
        with warnings.catch_warnings():
            # A file pickled by hand (not torch.save) makes torch warn about its protocol
            # before the restricted unpickler refuses it; the refusal is the message.
            warnings.filterwarnings("ignore", message="Detected pickle protocol")
            ckpt = torch.load(path, map_location="cpu", weights_only=True)
    except pickle.UnpicklingError as exc:
        if _pickles_code(path, exc):
            raise CheckpointError(
                f"{path} was refused: loading it would run arbitrary code (it pickles objects other than "
                "tensors and plain data); only usdemo checkpoints from a trusted source load"
            ) from None
        raise CheckpointError(f"{path} is not a readable checkpoint (corrupt, or not a checkpoint at all); "
                              "is the file complete?") from None
    except (RuntimeError, EOFError, zipfile.BadZipFile, OSError, ValueError, KeyError, IndexError,
            UnicodeDecodeError, AttributeError, TypeError) as exc:
        raise CheckpointError(f"{path} is not a readable checkpoint ({type(exc).__name__}: corrupt, or not a "
                              "checkpoint at all); is the file complete?") from None
    if not isinstance(ckpt, dict) or ckpt.get("format") != FORMAT:
        raise CheckpointError(f"{path} is not a usdemo quality-model checkpoint; train one with `usdemo train`")
    if ckpt.get("format_version", 0) > FORMAT_VERSION:
        raise CheckpointError(f"{path} was written by a newer usdemo ({ckpt.get('software_version')}); upgrade usdemo to read it")
    missing = [k for k in REQUIRED if k not in ckpt]
    if missing:
        raise CheckpointError(f"{path} is an incomplete usdemo checkpoint (missing {', '.join(missing)})")
    return ckpt


_CODE_OPS = ("GLOBAL", "STACK_GLOBAL", "INST", "OBJ", "REDUCE", "NEWOBJ", "NEWOBJ_EX", "BUILD")


def _pickles_code(path: Path, exc: Exception) -> bool:
    """Did the restricted unpickler refuse ``path`` because it pickles code (unsafe), rather
    than because it is not a pickle at all (corrupt)? A torch zip file names the global it
    refused; any other file is read with pickletools, which parses opcodes and runs nothing."""
    if "Unsupported global" in str(exc):
        return True
    if zipfile.is_zipfile(path):
        return False
    import pickletools

    try:
        with open(path, "rb") as fh:
            data = fh.read(64 * 2**20)
        return any(op.name in _CODE_OPS for op, _arg, _pos in pickletools.genops(data))
    except Exception:  # not a pickle stream: corrupt, not dangerous
        return False


def model_from_checkpoint(ckpt: dict, path: str | Path = "the checkpoint") -> torch.nn.Module:
    """Rebuild the network a checkpoint holds, weights and normalization included."""
    arch = ckpt["architecture"]
    model = build_model(arch["variant"], arch["backbone"], float(arch.get("dropout", 0.5)),
                        Normalization.from_dict(ckpt["normalization"]), arch.get("image_size"),
                        arch.get("objective", "paper"))
    try:
        model.load_state_dict(ckpt["model"], strict=True)
    except RuntimeError as exc:
        first = str(exc).splitlines()[0]
        raise CheckpointError(f"{path}: the weights do not fit a {arch['variant']}/{arch['backbone']} network ({first})") from None
    model.eval()
    return model


def load_model(path: str | Path, require_multimodal: bool = True) -> tuple[torch.nn.Module, dict]:
    """Load a trained quality model (eval mode, CPU) and its checkpoint dict."""
    ckpt = load_checkpoint(path)
    if require_multimodal and ckpt["architecture"]["variant"] == IMAGE_ONLY:
        raise CheckpointError(f"{path} holds only the warm-start image classifier; use best.pt of a finished run")
    return model_from_checkpoint(ckpt, path), ckpt


def prune_epoch_checkpoints(folder: Path, keep: int) -> None:
    """Keep the newest ``keep`` epoch-NNN.pt files (0 keeps all)."""
    if keep <= 0:
        return
    files = sorted(folder.glob("epoch-*.pt"))
    for old in files[:-keep]:
        old.unlink(missing_ok=True)
