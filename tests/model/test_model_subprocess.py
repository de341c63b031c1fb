"""The model commands as a user runs them (ablate, export in a subprocess), and training
killed with SIGKILL in the middle of writing a checkpoint, then resumed."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys

import pytest
import torch

from usdemo.jobs import run_to_end
from usdemo.model import load_checkpoint, resume_config
from usdemo.model.train import fit

pytestmark = pytest.mark.skipif(sys.platform == "win32", reason="SIGKILL is POSIX")

TINY = ["--backbone", "small", "--image-size", "32", "--batch-size", "16"]
ENV = dict(os.environ, PYTHONUNBUFFERED="1", OMP_NUM_THREADS="1")


def usdemo_run(*args, timeout=300):
    return subprocess.run([sys.executable, "-m", "usdemo", *map(str, args)], capture_output=True, text=True,
                          timeout=timeout, env=ENV)


@pytest.mark.slow
def test_ablate_then_export_in_a_subprocess(study, tmp_path):
    pytest.importorskip("onnxruntime")
    out = tmp_path / "ablation"
    run = usdemo_run("ablate", study, "--runs", "1", "--out", out, "--variants", "net4", "--epochs", "1",
                     "--warm-start-epochs", "0", *TINY)
    assert run.returncode == 0, run.stderr
    summary = json.loads((out / "ablation.json").read_text())
    assert summary["summary"]["net4"]["val_accuracy"]["n"] == 1 and not summary["leaky"]
    ckpt = out / "run-01" / "net4" / "last.pt"
    assert ckpt.is_file()
    onnx = tmp_path / "net4.onnx"
    exported = usdemo_run("export", ckpt, onnx)
    assert exported.returncode == 0, exported.stderr
    assert "onnxruntime matches PyTorch" in exported.stdout and onnx.stat().st_size > 1000


# The child trains; when it writes last.pt for the epoch to kill in, it puts half the
# bytes into the temporary file and SIGKILLs itself: a kill in the middle of the save,
# at a known point.
KILL_DURING_SAVE = r"""
import io, json, os, signal, sys
import torch
from usdemo.jobs import run_to_end
from usdemo.model import TrainConfig
from usdemo.model.train import fit

torch.set_num_threads(1)
cfg, kill_at = TrainConfig.from_dict(json.loads(sys.argv[1])), int(sys.argv[2])
real_save, seen = torch.save, []

def save(obj, f, *a, **k):
    if os.path.basename(str(f)) in ("last.pt", "last.pt.tmp"):  # whichever file the save writes
        seen.append(f)
        if len(seen) == kill_at:
            buf = io.BytesIO()
            real_save(obj, buf)
            with open(f, "wb") as fh:
                fh.write(buf.getvalue()[: len(buf.getvalue()) // 2])
            print("killing mid-save", flush=True)
            os.kill(os.getpid(), signal.SIGKILL)
    return real_save(obj, f, *a, **k)

torch.save = save
run_to_end(fit(cfg))
"""


def _same_weights(a, b):
    a, b = load_checkpoint(a)["model"], load_checkpoint(b)["model"]
    assert a.keys() == b.keys()
    for k in a:
        assert torch.allclose(a[k].float(), b[k].float(), atol=1e-6, rtol=1e-5), k


@pytest.mark.slow
def test_sigkill_during_a_checkpoint_save_then_resume(tiny_config, tmp_path):
    # one thread in all three runs: a reduction split over another thread count rounds otherwise
    straight = tiny_config.replace(out=str(tmp_path / "straight"), epochs=2, max_steps=3, threads=1)
    run_to_end(fit(straight))
    killed = straight.replace(out=str(tmp_path / "killed"))
    child = subprocess.run([sys.executable, "-c", KILL_DURING_SAVE, json.dumps(killed.to_dict()), "2"],
                           capture_output=True, text=True, timeout=300, env=ENV)
    assert child.returncode == -signal.SIGKILL, child.stderr
    assert "killing mid-save" in child.stdout
    run = tmp_path / "killed"
    assert (run / "last.pt.tmp").stat().st_size > 0  # the torn temporary file ...
    assert load_checkpoint(run / "last.pt")["epoch"] == 1  # ... never replaced the good last.pt
    run_to_end(fit(resume_config(run / "last.pt")))
    assert load_checkpoint(run / "last.pt")["epoch"] == 2
    _same_weights(tmp_path / "straight" / "last.pt", run / "last.pt")  # as if never killed
