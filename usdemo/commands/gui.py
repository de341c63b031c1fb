"""``usdemo gui`` (and ``usdemo`` with no command): the desktop app.

Qt is imported only inside :func:`run`, so the CLI and the core never load it otherwise.
"""

from __future__ import annotations

import ctypes
import ctypes.util
import importlib.util
import os
import re
import subprocess
import sys
from pathlib import Path
from typing import Callable, Mapping

from usdemo.commands.argtypes import number
from usdemo.errors import ConfigError

TABS = ("acquire", "annotate", "model", "runs", "ablation", "guide")


_seconds = number(float, low=0, high=600)


def add_parser(sub) -> None:
    p = sub.add_parser(
        "gui",
        help="open the app window (the default with no command)",
        description="Open the usdemo window: Acquire (record from a rig, simulated by default), "
        "Annotate and Model tabs. The study folder is asked for at start unless --study is given.",
    )
    p.add_argument("--study", metavar="DIR", help="study folder to open (created if missing); skips the question")
    p.add_argument("--rig", metavar="RIG.toml", help="rig file (docs/rig.md); default: the simulated rig")
    p.add_argument("--screenshot", metavar="FILE.png",
                   help="render the window offscreen, save it as FILE.png and exit (no display needed)")
    p.add_argument("--tab", choices=TABS, default="acquire", help="tab to show (default acquire); runs, ablation, guide: the Model tab's Runs, Ablation and Guide views")
    p.add_argument("--wait", type=_seconds, default=2.0, metavar="SECONDS",
                   help="with --screenshot: seconds of live view before the picture, counted from when "
                   "the rig is up (default 2)")
    p.set_defaults(handler="usdemo.commands.gui:run")


# Debian (and Ubuntu) packages of the libraries Qt's xcb platform plugin links; any
# other library is named by the Debian rule (libfoo.so.N -> libfooN, libfoo-N after a digit).
DEBIAN_PACKAGES = {
    "libxcb-icccm.so.4": "libxcb-icccm4", "libxcb-keysyms.so.1": "libxcb-keysyms1",
    "libxcb-cursor.so.0": "libxcb-cursor0", "libxcb-image.so.0": "libxcb-image0",
    "libxcb-render-util.so.0": "libxcb-render-util0", "libxkbcommon-x11.so.0": "libxkbcommon-x11-0",
    "libxkbcommon.so.0": "libxkbcommon0", "libxcb-xkb.so.1": "libxcb-xkb1", "libxcb-randr.so.0": "libxcb-randr0",
    "libxcb-shape.so.0": "libxcb-shape0", "libxcb-xfixes.so.0": "libxcb-xfixes0", "libxcb-sync.so.1": "libxcb-sync1",
    "libxcb-shm.so.0": "libxcb-shm0", "libxcb-render.so.0": "libxcb-render0", "libxcb-util.so.1": "libxcb-util1",
    "libxcb-xinerama.so.0": "libxcb-xinerama0", "libxcb-glx.so.0": "libxcb-glx0", "libxcb.so.1": "libxcb1",
    "libX11-xcb.so.1": "libx11-xcb1", "libX11.so.6": "libx11-6", "libEGL.so.1": "libegl1", "libGL.so.1": "libgl1",
    "libOpenGL.so.0": "libopengl0", "libfontconfig.so.1": "libfontconfig1", "libfreetype.so.6": "libfreetype6",
    "libdbus-1.so.3": "libdbus-1-3", "libglib-2.0.so.0": "libglib2.0-0", "libgthread-2.0.so.0": "libglib2.0-0",
    "libSM.so.6": "libsm6", "libICE.so.6": "libice6",
}

OFFSCREEN_HINT = "or use --screenshot FILE.png (or QT_QPA_PLATFORM=offscreen) to render without a window"


def debian_package(soname: str) -> str:
    """The Debian package that brings a shared library (``libxcb-icccm.so.4`` -> ``libxcb-icccm4``)."""
    if soname in DEBIAN_PACKAGES:
        return DEBIAN_PACKAGES[soname]
    match = re.fullmatch(r"(lib[\w+.-]+?)\.so\.(\d+)(?:\..*)?", soname)
    if not match:
        return soname
    stem, version = match.groups()
    return (stem + ("-" if stem[-1].isdigit() else "") + version).lower()


def xcb_plugin() -> Path | None:
    """Qt's xcb platform plugin in the installed PySide6, found without importing Qt."""
    spec = importlib.util.find_spec("PySide6")
    for folder in (spec.submodule_search_locations or []) if spec else []:
        plugin = Path(folder) / "Qt" / "plugins" / "platforms" / "libqxcb.so"
        if plugin.is_file():
            return plugin
    return None


def run_ldd(path: Path) -> str:
    """``ldd``'s report on a shared library ("" when ldd is not there or fails)."""
    try:
        return subprocess.run(["ldd", str(path)], capture_output=True, text=True, timeout=20).stdout
    except (OSError, subprocess.SubprocessError):
        return ""


def missing_libraries(ldd_output: str) -> list[str]:
    """The libraries ldd reports as "not found", each once, in its order."""
    missing: list[str] = []
    for line in ldd_output.splitlines():
        name, arrow, where = line.strip().partition("=>")
        if arrow and where.strip() == "not found" and name.strip() not in missing:
            missing.append(name.strip())
    return missing


def x_server_answers(display: str) -> bool:
    """Whether the X server ``display`` accepts a connection (asked through libxcb, as Qt does)."""
    try:
        xcb = ctypes.CDLL(ctypes.util.find_library("xcb") or "libxcb.so.1")
    except OSError:
        return True  # no libxcb to ask with: the library check has said what is missing
    xcb.xcb_connect.restype = ctypes.c_void_p
    xcb.xcb_connect.argtypes = [ctypes.c_char_p, ctypes.c_void_p]
    xcb.xcb_connection_has_error.argtypes = [ctypes.c_void_p]
    xcb.xcb_disconnect.argtypes = [ctypes.c_void_p]
    conn = xcb.xcb_connect(display.encode(), None)
    try:
        return bool(conn) and xcb.xcb_connection_has_error(conn) == 0
    finally:
        if conn:
            xcb.xcb_disconnect(conn)


def display_problem(env: Mapping[str, str], platform: str = sys.platform, plugin: Path | None = None,
                    ldd: Callable[[Path], str] = run_ldd,
                    answers: Callable[[str], bool] = x_server_answers) -> str:
    """Why Qt could not open a window here, in one line ("" when nothing is known to stop it).

    Checked before the QApplication exists, since Qt aborts the process with a multi-line
    message when its platform plugin cannot load. Only the X11 (xcb) platform is checked:
    the one Qt uses with QT_QPA_PLATFORM=xcb, or unset without a Wayland session.
    """
    if not platform.startswith("linux"):
        return ""
    chosen = env.get("QT_QPA_PLATFORM", "").strip().split(":")[0]
    if chosen not in ("", "xcb") or (not chosen and env.get("WAYLAND_DISPLAY")):
        return ""  # offscreen, wayland, vnc...: Qt's own choice, not checked here
    display = env.get("DISPLAY", "")
    if not display:
        return ("no display to open the window on (DISPLAY and WAYLAND_DISPLAY are unset); run it on a desktop, "
                f"{OFFSCREEN_HINT}")
    plugin = plugin if plugin is not None else xcb_plugin()
    if plugin is not None:
        missing = missing_libraries(ldd(plugin))
        if missing:
            packages = " ".join(dict.fromkeys(debian_package(m) for m in missing))
            return (f"the window cannot open: Qt's X11 platform needs {', '.join(missing)}, not installed; "
                    f"install them with `sudo apt-get install {packages}`, {OFFSCREEN_HINT}")
    if not answers(display):
        return (f"no X server answers on DISPLAY={display}; start the desktop (or Xvfb) or set DISPLAY to "
                f"a running one, {OFFSCREEN_HINT}")
    return ""


def _check_display(screenshot: bool) -> None:
    """Offscreen for screenshots; elsewhere fail in one line rather than abort inside Qt."""
    if screenshot:
        os.environ["QT_QPA_PLATFORM"] = "offscreen"
        return
    problem = display_problem(os.environ)
    if problem:
        raise ConfigError(problem)


def run(args) -> int:
    screenshot = getattr(args, "screenshot", None)
    if screenshot is not None and not str(screenshot).lower().endswith(".png"):
        raise ConfigError(f"{screenshot}: the screenshot is written as PNG; name it FILE.png")
    _check_display(screenshot is not None)
    from usdemo.gui.app import run_gui

    return run_gui(study_dir=getattr(args, "study", None), rig_path=getattr(args, "rig", None),
                   screenshot=screenshot, tab=getattr(args, "tab", "acquire"), wait_s=getattr(args, "wait", 2.0))
