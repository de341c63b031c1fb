"""The CLI in a subprocess: every command has --help; errors are one line, non-zero."""

from __future__ import annotations

import json
import subprocess
import sys

import pytest

COMMANDS = ["simulate", "info", "record", "recover", "retime", "devices", "simdev", "calibrate-time", "demo", "labels"]


def usdemo(*args, timeout=300):
    return subprocess.run([sys.executable, "-m", "usdemo", *args], capture_output=True, text=True, timeout=timeout)


def test_help_lists_every_command():
    out = usdemo("--help")
    assert out.returncode == 0
    for name in COMMANDS:
        assert name in out.stdout


@pytest.mark.parametrize("name", COMMANDS)
def test_each_command_has_help(name):
    out = usdemo(name, "--help")
    assert out.returncode == 0, out.stderr
    assert "usage: usdemo" in out.stdout


@pytest.mark.slow
def test_simulate_then_info(tmp_path):
    path = tmp_path / "s.h5"
    out = usdemo("simulate", str(path), "--subject", "2", "--seconds", "3", "--seed", "5", "--size", "96x72")
    assert out.returncode == 0, out.stderr
    assert path.exists()
    info = usdemo("info", str(path))
    assert info.returncode == 0, info.stderr
    assert "SIM-02" in info.stdout and "video" in info.stdout and "imu" in info.stdout
    js = json.loads(usdemo("info", str(path), "--json").stdout)
    assert js["streams"]["video"]["count"] == 91  # 3 s at 30 fps, both ends included
    assert js["streams"]["imu"]["rate_hz"] == pytest.approx(200, rel=0.01)
    assert js["streams"]["ft"]["rate_hz"] == pytest.approx(1000, rel=0.01)
    assert js["simulated"]
    # same seed, same content
    again = tmp_path / "s2.h5"
    assert usdemo("simulate", str(again), "--subject", "2", "--seconds", "3", "--seed", "5", "--size", "96x72").returncode == 0
    from usdemo.recording import Recording

    import numpy as np

    with Recording.open(path) as a, Recording.open(again) as b:
        assert np.array_equal(a.frames(range(a.n_frames)), b.frames(range(b.n_frames)))
        assert np.array_equal(a.stream("ft").data[:], b.stream("ft").data[:])


def test_simulate_refuses_to_overwrite(tmp_path):
    path = tmp_path / "s.h5"
    path.write_bytes(b"x")
    out = usdemo("simulate", str(path), "--seconds", "1")
    assert out.returncode == 2
    assert out.stderr.count("\n") == 1 and "already exists" in out.stderr
    assert path.read_bytes() == b"x"


@pytest.mark.parametrize(
    "content, message",
    [
        (None, "no such file"),
        (b"definitely not hdf5" * 100, "not an hdf5 file"),
    ],
)
def test_info_bad_files_one_line(tmp_path, content, message):
    path = tmp_path / "bad.h5"
    if content is not None:
        path.write_bytes(content)
    out = usdemo("info", str(path))
    assert out.returncode == 2
    assert out.stderr.startswith("usdemo: ")
    assert out.stderr.count("\n") == 1, out.stderr
    assert str(path) in out.stderr
    assert message in out.stderr.lower()
    assert "Traceback" not in out.stderr


def test_bad_option_values_are_one_line():
    out = usdemo("simulate", "x.h5", "--size", "big")
    assert out.returncode == 2
    assert "size must look like" in out.stderr


@pytest.mark.slow
def test_record_simulated_cli(tmp_path):
    path = tmp_path / "r.h5"
    out = usdemo("record", str(path), "--simulate", "--duration", "2", "--video-size", "160x120", "--quiet")
    assert out.returncode == 0, out.stderr
    assert "written of" in out.stdout
    info = json.loads(usdemo("info", str(path), "--json").stdout)
    assert info["complete"]
    # every stream is in the file, as many samples as the summary says were written (no
    # rate is asserted: bench/acquire.py measures those)
    import re

    written = {m[0]: int(m[1]) for m in re.findall(r"^\s+(\w+)\s+(\d+) written of\s+\d+ received", out.stdout, re.M)}
    assert set(written) == {"video", "imu", "ft"}, out.stdout
    for name, n in written.items():
        assert n > 0 and info["streams"][name]["count"] == n
