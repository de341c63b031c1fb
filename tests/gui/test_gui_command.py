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


FAKE_LDD = """#!/bin/sh
# ldd on a machine without the xcb helper libraries (what a fresh Debian lacks for Qt 6)
echo "	libQt6XcbQpa.so.6 => /opt/qt/libQt6XcbQpa.so.6 (0x00007f0000000000)"
echo "	libxcb-icccm.so.4 => not found"
echo "	libxcb-keysyms.so.1 => not found"
echo "	libxcb-cursor.so.0 => not found"
echo "	libxcb-icccm.so.4 => not found"
"""


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="the X11 library check is for Linux")
def test_missing_x11_libraries_are_named_in_one_line_with_their_package(tmp_path):
    bin_dir = tmp_path / "bin"
    bin_dir.mkdir()
    (bin_dir / "ldd").write_text(FAKE_LDD)
    (bin_dir / "ldd").chmod(0o755)
    env = {"PATH": f"{bin_dir}{os.pathsep}{os.environ.get('PATH', '')}", "DISPLAY": ":187", "QT_QPA_PLATFORM": "xcb"}
    out = run_gui(["gui", "--study", str(tmp_path / "study")], tmp_path, env_update=env, drop=("WAYLAND_DISPLAY",))
    assert out.returncode == 2, out.stderr
    lines = out.stderr.strip().splitlines()
    assert len(lines) == 1, out.stderr  # not Qt's multi-line abort
    assert "libxcb-icccm.so.4, libxcb-keysyms.so.1, libxcb-cursor.so.0" in lines[0]
    assert "sudo apt-get install libxcb-icccm4 libxcb-keysyms1 libxcb-cursor0" in lines[0]


def test_the_display_check_only_looks_where_qt_would():
    from usdemo.commands.gui import debian_package, display_problem

    def ldd(_):
        return "\tlibxkbcommon-x11.so.0 => not found\n\tlibfoo2.so.1 => not found\n"

    plugin = Path("libqxcb.so")
    up = dict(plugin=plugin, platform="linux", answers=lambda d: True)
    assert display_problem({"QT_QPA_PLATFORM": "offscreen"}, ldd=ldd, **up) == ""
    assert display_problem({"WAYLAND_DISPLAY": "wayland-0"}, ldd=ldd, **up) == ""  # Qt picks Wayland there
    assert display_problem({"DISPLAY": ":0"}, ldd=lambda _: "", **up) == ""
    assert "libxkbcommon-x11-0 libfoo2-1" in display_problem({"DISPLAY": ":0"}, ldd=ldd, **up)
    assert "no X server answers on DISPLAY=:3" in display_problem(
        {"DISPLAY": ":3", "QT_QPA_PLATFORM": "xcb"}, plugin=plugin, platform="linux", ldd=lambda _: "",
        answers=lambda d: False)
    assert display_problem({}, platform="darwin", ldd=ldd, plugin=plugin) == ""
    assert debian_package("libxcb-render-util.so.0") == "libxcb-render-util0"
    assert debian_package("libglib-2.0.so.0") == "libglib2.0-0"
