import sys
from pathlib import Path

import pytest
import torch

sys.path.insert(0, str(Path(__file__).parents[1] / "model"))
torch.set_num_threads(1)  # tiny models: a second thread only spins on a shared core

from fakes import write_study  # noqa: E402


@pytest.fixture(scope="session")
def tiny_run(tmp_path_factory) -> Path:
    """A tiny net4 trained on three fake subjects (s3 held out for validation): its run folder."""
    from usdemo.model import TrainConfig, fit, run_to_end

    folder = tmp_path_factory.mktemp("guide")
    write_study(folder / "study", subjects=("s1", "s2", "s3"), n_frames=40)
    cfg = TrainConfig(data=[str(folder / "study")], out=str(folder / "run"), backbone="small", image_size=32,
                      epochs=1, warm_start_epochs=0, batch_size=16, tensorboard=False, max_steps=2)
    run_to_end(fit(cfg))
    return folder / "run"
