"""``usdemo gui`` (and ``usdemo`` with no command): the desktop app.

Qt is imported only inside :func:`run`, so the CLI and the core never load it otherwise.
"""

from __future__ import annotations

import os
import sys

from usdemo.commands.argtypes import number
from usdemo.errors import ConfigError

TABS = ("acquire", "annotate", "model", "guide")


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
    p.add_argument("--tab", choices=TABS, default="acquire", help="tab to show (default acquire); guide: the Model tab's Guide view")
    p.add_argument("--wait", type=_seconds, default=2.0, metavar="SECONDS",
                   help="with --screenshot: seconds of live view before the picture, counted from when "
                   "the rig is up (default 2)")
    p.set_defaults(handler="usdemo.commands.gui:run")


def _check_display(screenshot: bool) -> None:
    """Offscreen for screenshots; elsewhere fail in one line rather than abort inside Qt."""
    if screenshot:
        os.environ["QT_QPA_PLATFORM"] = "offscreen"
        return
    if not sys.platform.startswith("linux"):
        return
    if any(os.environ.get(k) for k in ("DISPLAY", "WAYLAND_DISPLAY", "QT_QPA_PLATFORM")):
        return
    raise ConfigError("no display to open the window on (DISPLAY and WAYLAND_DISPLAY are unset); run it on a "
                      "desktop, set QT_QPA_PLATFORM=offscreen, or use --screenshot FILE.png")


def run(args) -> int:
    screenshot = getattr(args, "screenshot", None)
    if screenshot is not None and not str(screenshot).lower().endswith(".png"):
        raise ConfigError(f"{screenshot}: the screenshot is written as PNG; name it FILE.png")
    _check_display(screenshot is not None)
    from usdemo.gui.app import run_gui

    return run_gui(study_dir=getattr(args, "study", None), rig_path=getattr(args, "rig", None),
                   screenshot=screenshot, tab=getattr(args, "tab", "acquire"), wait_s=getattr(args, "wait", 2.0))
