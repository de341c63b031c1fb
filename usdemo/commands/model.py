"""``usdemo train | evaluate | ablate | export``: thin loops over the usdemo.model generators.

Importing this module is cheap (no torch): :func:`add_parsers` builds the argparse
subcommands and the handlers import the model code only when they run.
"""

from __future__ import annotations

import argparse
import io
import json
import os
import sys

from tqdm import tqdm

from usdemo.commands.argtypes import number
from usdemo.errors import ConfigError
from usdemo.jobs import run_in_terminal

BAR_KINDS = ("load", "step", "eval")  # the records a progress bar follows

VARIANT_CHOICES = ("net1", "net2", "net3", "net4")
OBJECTIVE_CHOICES = ("paper", "move", "move-rank")
# the ablation also trains a variant with another objective, named variant-objective (net4-move)
ABLATION_CHOICES = VARIANT_CHOICES + tuple(f"{v}-{o}" for o in OBJECTIVE_CHOICES[1:] for v in VARIANT_CHOICES)
BACKBONE_CHOICES = ("vgg16", "vgg16_bn", "small", "medium")


def _number(kind, minimum):
    return number(kind, low=minimum)


def _training_options(p: argparse.ArgumentParser, ablation: bool = False) -> None:
    if not ablation:
        p.add_argument("--variant", choices=VARIANT_CHOICES, help="Net1 S+P, Net2 S+F, Net3 S,P,F parallel, Net4 S+[P,F] (default net4)")
        p.add_argument("--objective", choices=OBJECTIVE_CHOICES,
                       help="paper: (S, P, F) -> y, the paper's (default); move: from the image and state now, the label "
                            "after a move within the guidance bound (pairs of frames of one recording); move-rank: move "
                            "and a ranking loss between two moves of one image")
    p.add_argument("--epochs", type=_number(int, 0), metavar="N", help="epochs of joint training (default 20, the paper's)")
    p.add_argument("--warm-start-epochs", type=_number(int, 0), metavar="N", help="epochs of the image-only warm start (default: as --epochs)")
    p.add_argument("--batch-size", type=_number(int, 1), metavar="N", help="batch size per process (default 20)")
    p.add_argument("--lr", type=_number(float, 1e-12), metavar="X", help="SGD learning rate (default 0.001)")
    p.add_argument("--branch-lr-scale", type=_number(float, 1e-12), metavar="X",
                   help="the pose/force MLP and the head train at lr * X (default 10; 1 is one rate for all)")
    p.add_argument("--branch-init", type=_number(float, 0.0), metavar="X",
                   help="the head's pose/force columns start at X * their default init (default 0.1; 0: zeros)")
    p.add_argument("--backbone", choices=BACKBONE_CHOICES, help="image encoder (default vgg16; 'small' for a CPU, 'medium' twice its channels)")
    p.add_argument("--image-size", type=_number(int, 32), metavar="N", help="input size, a multiple of 32 (default: the backbone's, 224 or 64)")
    p.add_argument("--pretrained", metavar="PATH", help="torchvision VGG weights file (vgg16-397923af.pth); never downloaded")
    p.add_argument("--device", metavar="D", help="auto (default), cpu, cuda, cuda:N or mps")
    p.add_argument("--labels", choices=("auto", "merged", "sim"), help="merged annotations, the phantom's truth, or auto (default)")
    p.add_argument("--seed", type=int, metavar="N", help="random seed (default 0)")
    p.add_argument("--workers", type=_number(int, 0), metavar="N", help="DataLoader workers when frames are not cached (default 0 on a CPU, several on a GPU)")
    p.add_argument("--cache", choices=("auto", "yes", "no"), help="hold resized frames in memory (auto: if they fit 2 GiB)")
    p.add_argument("--threads", type=_number(int, 1), metavar="N", help="CPU threads per process")
    p.add_argument("--class-weight", choices=("none", "balanced"),
                   help="balanced: weigh each class by the inverse of its share of the training frames (default none)")
    p.add_argument("--select", choices=("balanced_accuracy", "ranking"),
                   help="what chooses best.pt on validation: ranking (default): how often two moves from one image "
                        "are ranked as their labels are, then balanced accuracy; or balanced_accuracy")
    p.add_argument("--patience", type=_number(int, 1), metavar="N",
                   help="early stopping: end training after N epochs without a better validation (default: off)")


def add_parsers(sub) -> None:
    """Add train, evaluate and ablate to an argparse subparsers object (export: commands/interop.py)."""
    p = sub.add_parser("train", help="train the quality model on labelled recordings",
                       description="Train the multi-modal quality model (image, probe pose, contact force -> good/bad): "
                       "an image-only warm start, then joint training. Validation holds one subject out.")
    p.add_argument("data", nargs="+", metavar="DATA", help="recordings (.h5) or study folders")
    p.add_argument("--out", required=True, metavar="RUN_DIR", help="run folder: best.pt, last.pt, metrics.csv, report.json")
    _training_options(p)
    p.add_argument("--val-subject", metavar="S", help="subject held out for validation (default: the last in sorted order)")
    p.add_argument("--split", choices=("subject", "random", "none"), help="subject (default), random frames (leaky), none")
    p.add_argument("--keep-epochs", type=_number(int, 0), metavar="N", help="per-epoch checkpoints kept (default 5, 0 = all)")
    p.add_argument("--no-augment", action="store_true", help="no gain/contrast/shift jitter")
    p.add_argument("--resume", metavar="CKPT", help="continue a run exactly from its last.pt (or any epoch checkpoint)")
    p.set_defaults(handler="usdemo.commands.model:train")

    p = sub.add_parser("evaluate", help="score a trained model on labelled recordings",
                       description="Accuracy, balanced accuracy, ROC-AUC, F1, confusion matrix and calibration error, "
                       "overall and per subject.")
    p.add_argument("checkpoint", metavar="CKPT")
    p.add_argument("data", nargs="+", metavar="DATA", help="recordings (.h5) or study folders")
    p.add_argument("--json", action="store_true", help="machine-readable output")
    p.add_argument("--labels", choices=("auto", "merged", "sim"), default="auto")
    p.add_argument("--device", default="auto", metavar="D")
    p.add_argument("--batch-size", type=_number(int, 1), default=64, metavar="N")
    p.set_defaults(handler="usdemo.commands.model:evaluate")

    p = sub.add_parser("ablate", help="the paper's ablation: image-only and Net1-Net4, by subject, several seeds",
                       description="Train the image-only model and Net1-Net4 on grouped k-fold by subject (each fold's "
                       "subjects held out and scored once), SEEDS times per fold: one image-only warm start per fold and "
                       "seed, then every model the same --epochs from it (epoch 0 may be kept). Writes a mean +- std "
                       "table, a bar chart and every model's held-out predictions (test_scores.npz) for pairing by "
                       "subject; --resume goes on where a stopped ablation stopped.")
    p.add_argument("data", nargs="+", metavar="DATA", help="recordings (.h5) or study folders (three subjects or more)")
    p.add_argument("--folds", type=_number(int, 2), default=5, metavar="K", help="folds by subject (default 5)")
    p.add_argument("--runs", type=_number(int, 1), default=None, metavar="N", help="run only the first N folds (default all)")
    p.add_argument("--seeds", type=_number(int, 1), default=1, metavar="S",
                   help="training runs per fold (the paper trained each network 5 times)")
    p.add_argument("--resume", action="store_true", help="go on with the ablation in --out (finished models are read back)")
    p.add_argument("--out", required=True, metavar="DIR")
    p.add_argument("--variants", nargs="+", choices=ABLATION_CHOICES, default=list(VARIANT_CHOICES),
                   help="models beside the image-only one (default net1-net4); net4-move is Net4 with --objective move")
    _training_options(p, ablation=True)
    p.set_defaults(handler="usdemo.commands.model:ablate")

    # `usdemo export onnx` is registered with the export family in usdemo/commands/interop.py.


# argparse name -> TrainConfig field
_FIELDS = {
    "variant": "variant", "epochs": "epochs", "warm_start_epochs": "warm_start_epochs", "batch_size": "batch_size",
    "lr": "lr", "branch_lr_scale": "branch_lr_scale", "branch_init": "branch_init", "backbone": "backbone", "image_size": "image_size", "pretrained": "pretrained", "device": "device",
    "labels": "labels", "seed": "seed", "workers": "num_workers", "cache": "cache", "threads": "threads",
    "val_subject": "val_subject", "split": "split", "keep_epochs": "keep_epochs", "objective": "objective",
    "patience": "patience", "class_weight": "class_weight", "select": "select",
}


def _given(args) -> dict:
    out = {field: getattr(args, name) for name, field in _FIELDS.items() if getattr(args, name, None) is not None}
    if getattr(args, "no_augment", False):
        out["augment"] = False
    return out


def _config_from_args(args):
    from usdemo.model.config import TrainConfig
    from usdemo.model.train import resume_config

    given = _given(args)
    if not args.resume:
        return TrainConfig(data=list(args.data), out=args.out, **given)
    try:
        return resume_config(args.resume, data=list(args.data), out=args.out, **given)
    except ConfigError as exc:
        flags = {field: "--" + name.replace("_", "-") for name, field in _FIELDS.items()}
        message = str(exc)
        for field, flag in flags.items():
            message = message.replace(field + ",", flag + ",").replace(field + " cannot", flag + " cannot")
        raise ConfigError(message) from None


def _is_main_process() -> bool:
    return int(os.environ.get("RANK", "0")) == 0


def _terminal(enabled: bool = True):
    """Where the progress bars go: the terminal's stderr, or nowhere (another DDP rank)."""
    return sys.stderr if enabled else io.StringIO()


def train(args) -> int:
    from usdemo.model.report import epoch_line, training_summary
    from usdemo.model.train import fit

    cfg = _config_from_args(args)
    main = _is_main_process()

    def show(event) -> None:
        if main and event.kind == "epoch":
            tqdm.write(epoch_line(event))
        elif main and event.kind == "status" and event.message:
            tqdm.write(event.message)

    result = run_in_terminal(fit(cfg), unit="batch", stream=_terminal(main), on_progress=show, kinds=BAR_KINDS)
    if main and result is not None:
        for line in training_summary(result):
            print(line)
    return 0


def evaluate(args) -> int:
    from usdemo.model.evaluate import evaluate as run_evaluation
    from usdemo.model.metrics import jsonable
    from usdemo.model.report import evaluation_summary

    job = run_evaluation(args.checkpoint, args.data, labels=args.labels, device=args.device, batch_size=args.batch_size)
    result = run_in_terminal(job, desc="evaluate", unit="batch", kinds=BAR_KINDS)
    if args.json:
        print(json.dumps(jsonable(result), indent=2))
        return 0
    for line in evaluation_summary(result):
        print(line)
    return 0


def ablate(args) -> int:
    from usdemo.model.ablation import ablate as run_ablation
    from usdemo.model.config import TrainConfig
    from usdemo.model.report import ablation_run_line, ablation_summary

    given = _given(args)
    cfg = TrainConfig(data=list(args.data), out=args.out, **given)

    def show(event) -> None:
        if event.kind == "run":
            tqdm.write(ablation_run_line(event))

    job = run_ablation(cfg, runs=args.runs, variants=tuple(args.variants), folds=args.folds, seeds=args.seeds,
                       resume=args.resume)
    result = run_in_terminal(job, unit="batch",
                             on_progress=show, kinds=BAR_KINDS)
    for line in ablation_summary(result, args.out):
        print(line)
    return 0


def export(args) -> int:
    from usdemo.interop.onnx_export import export_model

    result = export_model(args.checkpoint, args.out, opset=args.opset, check=not args.no_check)
    check = "not checked (onnxruntime not installed)" if result["max_abs_diff"] is None else \
        f"onnxruntime matches PyTorch to {result['max_abs_diff']:.2e}"
    if args.no_check:
        check = "not checked"
    print(f"wrote {result['path']}: {result['variant']}, input {result['image_size']}x{result['image_size']}, "
          f"opset {result['opset']}, metadata usdemo.* (input size, resize, normalisation); {check}")
    return 0
