"""ONNX export: metadata_props, the documented frame preparation run through onnxruntime, and refusals."""

import dataclasses
import re
from pathlib import Path

import numpy as np
import pytest
import torch

from usdemo.cli import main

onnx = pytest.importorskip("onnx")
onnxruntime = pytest.importorskip("onnxruntime")

DOCS = Path(__file__).resolve().parents[2] / "docs" / "interop.md"
SIZE = 64


@pytest.fixture(scope="module")
def checkpoint(tmp_path_factory):
    from usdemo.model import TrainConfig
    from usdemo.model.checkpoint import save_checkpoint
    from usdemo.model.data import Normalization
    from usdemo.model.network import build_model

    torch.manual_seed(0)
    norm = Normalization(pose_mean=(0.9, 0.1, 0.0, 0.1), pose_std=(0.1, 0.2, 0.2, 0.2),
                         wrench_mean=(0, 0, 5, 0, 0, 0), wrench_std=(1, 1, 2, 0.1, 0.1, 0.1))
    model = build_model("net4", "small", 0.5, norm, SIZE)
    cfg = TrainConfig(data=["study"], backbone="small", image_size=SIZE, labels="merged")
    path = tmp_path_factory.mktemp("run") / "best.pt"
    save_checkpoint(path, {"model": model.state_dict(), "optimizer": {}, "epoch": 1, "config": dataclasses.asdict(cfg),
                           "normalization": norm.to_dict(), "variant": "net4",
                           "architecture": {"variant": "net4", "backbone": "small", "dropout": 0.5, "image_size": SIZE}})
    return path


def _snippet() -> str:
    blocks = re.findall(r"```python\n(.*?)```", DOCS.read_text(encoding="utf-8"), flags=re.S)
    return next(b for b in blocks if "onnxruntime.InferenceSession" in b)


def test_metadata_and_the_documented_preparation_give_pytorchs_answer(checkpoint, tmp_path, monkeypatch, capsys):
    from usdemo.model.checkpoint import load_model
    from usdemo.model.frames import resize_frames

    monkeypatch.chdir(tmp_path)
    assert main(["export", "onnx", str(checkpoint), "model.onnx"]) == 0
    assert "metadata" in capsys.readouterr().out
    props = {p.key: p.value for p in onnx.load("model.onnx").metadata_props}
    assert props["usdemo.variant"] == "net4" and props["usdemo.input_size"] == str(SIZE)
    assert "INTER_AREA" in props["usdemo.resize"] and "/ 255" in props["usdemo.normalisation"]
    assert props["usdemo.objective"] == "paper" and "cross-entropy" in props["usdemo.objective_meaning"]
    assert props["usdemo.labels"] == "merged"
    assert re.fullmatch(r"[0-9a-f]{40}(\+dirty)?|unknown.*", props["usdemo.commit"])
    # The snippet of docs/interop.md, as a robot's code would run it.
    namespace: dict = {}
    exec(compile(_snippet(), "docs/interop.md", "exec"), namespace)
    y, x = np.mgrid[0:120, 0:160]
    frame = np.stack([x, y * 2, (x + y) % 256], axis=2).astype(np.uint8)  # 160x120: stretched to 64x64
    pose, wrench = [0.95, 0.1, -0.2, 0.2], [0.3, -0.2, 6.0, 0.01, 0.02, 0.0]
    got = namespace["p_good"](frame, pose, wrench)
    model, _ = load_model(checkpoint)
    image = torch.from_numpy(resize_frames(frame[None], SIZE)).float() / 255.0  # what training feeds the network
    with torch.no_grad():
        logits = model(image, torch.tensor([pose]), torch.tensor([wrench]))
    want = float(torch.softmax(logits, dim=1)[0, 1])
    assert abs(got - want) < 2e-6


def test_not_a_checkpoint_is_named_for_what_it_is(checkpoint, tmp_path, capsys):
    from interop_data import make_streams, write_recording

    rec = tmp_path / "scan.h5"
    write_recording(rec, make_streams())
    assert main(["export", "onnx", str(rec), str(tmp_path / "a.onnx")]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "is an HDF5 file (a usdemo recording?)" in err and "arbitrary code" not in err
    garbage = tmp_path / "garbage.pt"
    garbage.write_bytes(np.random.default_rng(0).integers(1, 127, 4096, dtype=np.uint8).tobytes())
    assert main(["export", "onnx", str(garbage), str(tmp_path / "b.onnx")]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "is corrupt or not a PyTorch checkpoint" in err and "arbitrary code" not in err
    assert not (tmp_path / "a.onnx").exists() and not (tmp_path / "b.onnx").exists()
