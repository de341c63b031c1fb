"""``usdemo gui`` (and plain ``usdemo``) end to end, in a subprocess: screenshots and the no-display error."""

import os
import struct
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]

SMALL_RIG = """\
[rig]
name = "small simulated rig"
[video]
driver = "sim"
width = 160
height = 120
fps = 30
[imu]
driver = "sim"
rate_hz = 100
[ft]
driver = "sim"
rate_hz = 500
[simulation]
demonstration_s = 30.0
"""


def run_gui(args, tmp_path, env_update=None, drop=()):
    env = dict(os.environ, USDEMO_CONFIG_DIR=str(tmp_path / "config"))
    for key in drop:
        env.pop(key, None)
    env.update(env_update or {})
    return subprocess.run([sys.executable, "-m", "usdemo", *args], capture_output=True, text=True,
                          timeout=240, cwd=ROOT, env=env)


def png_size(path: Path) -> tuple[int, int]:
    head = path.read_bytes()[:24]
    assert head[:8] == b"\x89PNG\r\n\x1a\n", "not a PNG file"
    return struct.unpack(">II", head[16:24])


@pytest.mark.slow
def test_screenshot_writes_an_image_of_the_window_size(tmp_path):
    rig = tmp_path / "rig.toml"
    rig.write_text(SMALL_RIG)
    shot = tmp_path / "acquire.png"
    # Without a display, and with a platform that would need one: --screenshot goes offscreen by itself.
    out = run_gui(["gui", "--study", str(tmp_path / "study"), "--rig", str(rig), "--screenshot", str(shot),
                   "--wait", "0.5"], tmp_path, env_update={"QT_QPA_PLATFORM": "xcb"}, drop=("DISPLAY", "WAYLAND_DISPLAY"))
    assert out.returncode == 0, out.stderr
    assert png_size(shot) == (1280, 800)
    assert (tmp_path / "study" / "study.json").exists()


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="the display check is for Linux (X11/Wayland)")
@pytest.mark.parametrize("args", [["gui", "--study", "STUDY"], []], ids=["gui", "no-command"])
def test_no_display_is_one_clear_line(tmp_path, args):
    args = [str(tmp_path / "study") if a == "STUDY" else a for a in args]
    out = run_gui(args, tmp_path, drop=("DISPLAY", "WAYLAND_DISPLAY", "QT_QPA_PLATFORM"))
    assert out.returncode == 2  # plain `usdemo` is the GUI too, so it says the same
    lines = out.stderr.strip().splitlines()
    assert len(lines) == 1 and "QT_QPA_PLATFORM=offscreen" in lines[0] and "--screenshot" in lines[0]


def test_a_bad_screenshot_name_is_refused(tmp_path):
    out = run_gui(["gui", "--study", str(tmp_path / "study"), "--screenshot", str(tmp_path / "shot.jpg")], tmp_path)
    assert out.returncode == 2 and "PNG" in out.stderr and "Traceback" not in out.stderr
