"""DistributedDataParallel with two CPU processes (gloo), launched as torchrun would."""

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest
import torch.distributed

from usdemo.model import load_checkpoint

pytestmark = pytest.mark.skipif(not torch.distributed.is_available(), reason="torch built without distributed")


@pytest.mark.slow
def test_two_cpu_processes_train_one_model(study, tmp_path):
    out = tmp_path / "run"
    job = Path(__file__).with_name("ddp_job.py")
    env = {**os.environ, "OMP_NUM_THREADS": "1", "PYTHONWARNINGS": "error"}
    proc = subprocess.run(
        [sys.executable, "-m", "torch.distributed.run", "--standalone", "--nproc_per_node", "2", str(job), str(study), str(out)],
        capture_output=True, text=True, timeout=240, env=env, cwd=Path(__file__).parents[2],
    )
    assert proc.returncode == 0, proc.stderr[-3000:]
    ranks = [json.loads((out / f"rank-{r}.json").read_text()) for r in (0, 1)]
    assert all(r["kinds"][-1] == "done" and r["kinds"].count("epoch") == 2 for r in ranks)
    assert ranks[0]["best"] == ranks[1]["best"] == str(out / "best.pt")
    ckpt = load_checkpoint(out / "best.pt")
    assert ckpt["world_size"] == 2
    assert ckpt["metrics"]["train_samples"] == 2 * 2 * 8  # both ranks' steps were counted
    assert not any(out.glob("*.tmp"))
