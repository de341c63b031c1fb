"""The layout's rules (docs/architecture.md, STYLE.md points 1 and 9), checked on the tree itself.

- no module outside usdemo.gui loads Qt: every core module is imported in a fresh interpreter;
- every module inside usdemo.gui imports Qt or pyqtgraph itself (Qt-free code belongs in core);
- usdemo.acquire imports nothing from usdemo.sim, not even lazily inside a function
  (rigs are built above both, in usdemo/rig.py);
- no module is longer than 600 lines.
"""

import ast
import pkgutil
import subprocess
import sys
from pathlib import Path

import pytest

import usdemo

QT_MODULES = ("PySide6", "pyqtgraph", "shiboken6")
PACKAGE = Path(usdemo.__file__).parent
MAX_LINES = 600


def _core_modules():
    for info in pkgutil.walk_packages(usdemo.__path__, "usdemo."):
        if info.name.startswith("usdemo.gui") or info.name == "usdemo.__main__":
            continue
        yield info.name


def _files(under: str = ""):
    return sorted((PACKAGE / under).rglob("*.py"))


def _imports_in(source: str, package: str) -> set[str]:
    """Every module a source imports, at the top or inside a function (relative ones resolved)."""
    out = set()
    for node in ast.walk(ast.parse(source)):
        if isinstance(node, ast.Import):
            out.update(alias.name for alias in node.names)
        elif isinstance(node, ast.ImportFrom):
            base = package.rsplit(".", node.level - 1)[0] if node.level else ""
            name = ".".join(x for x in (base, node.module) if x)
            out.add(name)
            out.update(f"{name}.{alias.name}" for alias in node.names)
        elif isinstance(node, ast.Call) and getattr(node.func, "attr", getattr(node.func, "id", "")) == "import_module":
            if node.args and isinstance(node.args[0], ast.Constant) and isinstance(node.args[0].value, str):
                out.add(node.args[0].value)
    return out


def _imported(path: Path) -> set[str]:
    package = ".".join(("usdemo",) + path.relative_to(PACKAGE).parent.parts)
    return _imports_in(path.read_text(encoding="utf-8"), package)


@pytest.mark.slow
def test_core_modules_do_not_load_qt():
    names = list(_core_modules())
    for moved in ("usdemo.cli", "usdemo.acquire.session", "usdemo.acquire.health", "usdemo.acquire.pacing",
                  "usdemo.recording.frame_cache", "usdemo.recording.decoder", "usdemo.annotate.review",
                  "usdemo.annotate.workspace", "usdemo.annotate.progress", "usdemo.rig", "usdemo.jobs"):
        assert moved in names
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


def test_every_gui_module_is_a_view():
    views = [p for p in _files("gui") if p.name != "__init__.py"]
    assert {p.relative_to(PACKAGE / "gui").as_posix() for p in views if p.parent == PACKAGE / "gui"} == {
        "app.py", "main_window.py", "palette.py", "study_dialog.py", "worker.py"}
    assert {p.parent.name for p in views if p.parent != PACKAGE / "gui"} == {"acquire", "annotate", "model"}
    qt_free = [p.relative_to(PACKAGE).as_posix() for p in views
               if not any(name.split(".")[0] in QT_MODULES for name in _imported(p))]
    assert qt_free == [], f"Qt-free modules in usdemo/gui (move them to core): {qt_free}"


def test_acquire_imports_nothing_from_sim():
    offending = {p.relative_to(PACKAGE).as_posix(): sorted(n for n in _imported(p) if n.startswith("usdemo.sim"))
                 for p in _files("acquire")}
    offending = {k: v for k, v in offending.items() if v}
    assert offending == {}, f"usdemo.acquire must not import usdemo.sim: {offending}"


def test_the_import_check_sees_lazy_and_relative_imports():
    source = ("def f():\n    from usdemo.sim.devices import imu\n    import usdemo.sim.record\n"
              "    from ..sim import phantom\n    importlib.import_module('usdemo.sim.render')\n")
    names = _imports_in(source, "usdemo.acquire")
    assert {"usdemo.sim.devices.imu", "usdemo.sim.record", "usdemo.sim.phantom", "usdemo.sim.render"} <= names


def test_no_module_is_over_600_lines():
    long = {p.relative_to(PACKAGE).as_posix(): n for p in _files()
            if (n := len(p.read_text(encoding="utf-8").splitlines())) > MAX_LINES}
    assert long == {}, f"split these along their seams: {long}"
