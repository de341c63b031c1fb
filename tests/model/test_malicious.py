"""Checkpoints and --pretrained files that would run code when unpickled are refused, and
the payload provably never runs: it would leave a file, and the file is not there."""

from __future__ import annotations

import pickle

import pytest
import torch

from usdemo.errors import ConfigError
from usdemo.jobs import run_to_end
from usdemo.model import CheckpointError, load_checkpoint
from usdemo.model.checkpoint import FORMAT
from usdemo.model.train import fit


class LeavesAMark:
    """Unpickling this calls open(marker, "w"): the file appears iff the payload ran."""

    def __init__(self, marker):
        self.marker = str(marker)

    def __reduce__(self):
        return (open, (self.marker, "w"))


def _evil(path, marker, wrap=lambda p: {"format": FORMAT, "model": p}):
    torch.save(wrap(LeavesAMark(marker)), path)
    return path


def test_the_payload_does_run_when_unpickled_unsafely(tmp_path):
    """The control: without weights_only the payload runs, so its absence below means something."""
    marker = tmp_path / "ran"
    path = _evil(tmp_path / "evil.pt", marker)
    torch.load(path, weights_only=False)["model"].close()
    assert marker.exists()


def test_malicious_checkpoint_is_refused_and_never_runs(tmp_path):
    marker = tmp_path / "ran"
    path = _evil(tmp_path / "evil.pt", marker)
    with pytest.raises(CheckpointError, match=r"evil\.pt was refused: loading it would run arbitrary code"):
        load_checkpoint(path)
    assert not marker.exists()


def test_malicious_checkpoint_through_the_cli(tmp_path, capsys):
    from usdemo.cli import main

    marker = tmp_path / "ran"
    path = _evil(tmp_path / "evil.pt", marker)
    assert main(["export", "onnx", str(path), str(tmp_path / "m.onnx")]) == 2
    err = capsys.readouterr().err
    assert err.startswith("usdemo: ") and "would run arbitrary code" in err
    assert "Traceback" not in err and err.count("\n") == 1
    assert not marker.exists() and not (tmp_path / "m.onnx").exists()


@pytest.mark.parametrize("kind", ["malicious", "truncated", "not-weights"])
def test_bad_pretrained_file_is_refused_and_never_runs(tiny_config, tmp_path, kind):
    marker = tmp_path / "ran"
    path = tmp_path / "vgg16.pth"
    if kind == "malicious":
        _evil(path, marker, wrap=lambda p: {"features.0.weight": p})
        match = r"cannot read pretrained weights .*vgg16\.pth: UnpicklingError"
    elif kind == "truncated":
        good = tmp_path / "good.pth"
        torch.save({"features.0.weight": torch.zeros(64, 3, 3, 3)}, good)
        path.write_bytes(good.read_bytes()[: good.stat().st_size // 2])
        match = r"cannot read pretrained weights .*vgg16\.pth: "
    else:
        with path.open("wb") as fh:
            pickle.dump([1, 2, 3], fh)
        match = r"vgg16\.pth"
    with pytest.raises(ConfigError, match=match) as info:
        run_to_end(fit(tiny_config.replace(pretrained=str(path))))
    assert "\n" not in str(info.value)
    assert not marker.exists()
    assert not (tmp_path / "run" / "best.pt").exists()  # nothing was trained on a refused start


def test_a_hand_pickled_payload_is_refused_as_unsafe(tmp_path):
    marker = tmp_path / "ran"
    path = tmp_path / "evil.pt"
    with path.open("wb") as fh:
        pickle.dump({"format": FORMAT, "model": LeavesAMark(marker)}, fh, protocol=4)
    with pytest.raises(CheckpointError, match="would run arbitrary code"):
        load_checkpoint(path)
    assert not marker.exists()


@pytest.mark.parametrize("content", [bytes(range(256)) * 8, b"hello, not a checkpoint\n", b"PK\x03\x04broken zip"])
def test_a_garbage_file_is_called_corrupt_not_dangerous(tmp_path, content):
    path = tmp_path / "best.pt"
    path.write_bytes(content)
    with pytest.raises(CheckpointError, match="not a readable checkpoint") as info:
        load_checkpoint(path)
    assert "arbitrary code" not in str(info.value) and "\n" not in str(info.value)
