"""The core never imports Qt (STYLE.md point 1): only usdemo.gui may."""

import pkgutil
import subprocess
import sys

import pytest

import usdemo

QT_MODULES = ("PySide6", "pyqtgraph", "shiboken6")


def _core_modules():
    for info in pkgutil.walk_packages(usdemo.__path__, "usdemo."):
        if info.name.startswith("usdemo.gui") or info.name == "usdemo.__main__":
            continue
        yield info.name


@pytest.mark.slow
def test_core_modules_do_not_load_qt():
    names = list(_core_modules())
    assert "usdemo.cli" in names
    code = (
        "import importlib, sys\n"
        f"for name in {names!r}:\n"
        "    importlib.import_module(name)\n"
        f"bad = [m for m in sys.modules if m.split('.')[0] in {QT_MODULES!r}]\n"
        "print(','.join(bad))\n"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert out.returncode == 0, out.stderr
    assert out.stdout.strip() == "", f"core imported Qt: {out.stdout.strip()}"
