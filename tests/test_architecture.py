"""The layout's rules (docs/architecture.md, STYLE.md points 1 and 9), checked on the tree itself.

- no module outside usdemo.gui loads Qt: every core module is imported in a fresh interpreter;
- every module inside usdemo.gui imports Qt or pyqtgraph itself (Qt-free code belongs in core);
- usdemo.acquire imports nothing from usdemo.sim, not even lazily inside a function
  (rigs are built above both, in usdemo/rig.py), and usdemo.model nothing from usdemo.guide
  (guidance stands on the model; what both need, such as the run's feasible-set file, is below);
- no module is longer than 600 lines;
- no two modules import each other, directly or round a longer circle (a lower floor
  never needs a higher one), at the top or inside a function;
- every ``pytest.raises`` in the tests says which error it expects (``match=``).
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
TESTS = Path(__file__).resolve().parent
# (lower package, the higher one it must never import, why)
FLOORS = [("acquire", "sim", "rigs are built above both, in usdemo/rig.py"),
          ("model", "guide", "guidance stands on the model; put what both need in usdemo.model")]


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
        "app.py", "main_window.py", "palette.py", "relay.py", "study_dialog.py", "study_hub.py", "study_reader.py",
        "worker.py"}
    assert {p.parent.name for p in views if p.parent != PACKAGE / "gui"} == {"acquire", "annotate", "model"}
    qt_free = [p.relative_to(PACKAGE).as_posix() for p in views
               if not any(name.split(".")[0] in QT_MODULES for name in _imported(p))]
    assert qt_free == [], f"Qt-free modules in usdemo/gui (move them to core): {qt_free}"


@pytest.mark.parametrize(("lower", "higher", "why"), FLOORS, ids=[f"{a}-not-{b}" for a, b, _ in FLOORS])
def test_a_lower_package_imports_nothing_from_a_higher_one(lower, higher, why):
    offending = {p.relative_to(PACKAGE).as_posix(): sorted(n for n in _imported(p) if n.startswith(f"usdemo.{higher}"))
                 for p in _files(lower)}
    offending = {k: v for k, v in offending.items() if v}
    assert offending == {}, f"usdemo.{lower} must not import usdemo.{higher} ({why}): {offending}"


def test_the_import_check_sees_lazy_and_relative_imports():
    source = ("def f():\n    from usdemo.sim.devices import imu\n    import usdemo.sim.record\n"
              "    from ..sim import phantom\n    importlib.import_module('usdemo.sim.render')\n")
    names = _imports_in(source, "usdemo.acquire")
    assert {"usdemo.sim.devices.imu", "usdemo.sim.record", "usdemo.sim.phantom", "usdemo.sim.render"} <= names


def test_no_module_is_over_600_lines():
    long = {p.relative_to(PACKAGE).as_posix(): n for p in _files()
            if (n := len(p.read_text(encoding="utf-8").splitlines())) > MAX_LINES}
    assert long == {}, f"split these along their seams: {long}"


def _module_name(path: Path) -> str:
    parts = path.relative_to(PACKAGE.parent).with_suffix("").parts
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


def _is_type_checking(test: ast.expr) -> bool:
    return getattr(test, "id", getattr(test, "attr", None)) == "TYPE_CHECKING"


def _module_imports(path: Path, modules: set[str]) -> set[str]:
    """The usdemo modules ``path`` imports when it runs (not under ``if TYPE_CHECKING``).

    ``from usdemo.x import y`` is an import of usdemo.x.y where y is a module, else of usdemo.x.
    """
    name = _module_name(path)
    package = name if path.name == "__init__.py" else name.rpartition(".")[0]
    found: set[str] = set()

    def visit(node: ast.AST) -> None:
        for child in ast.iter_child_nodes(node):
            if isinstance(child, ast.If) and _is_type_checking(child.test):
                for other in child.orelse:
                    visit_one(other)
                continue
            visit_one(child)

    def visit_one(node: ast.AST) -> None:
        if isinstance(node, ast.Import):
            found.update(alias.name for alias in node.names)
        elif isinstance(node, ast.ImportFrom):
            base = package.rsplit(".", node.level - 1)[0] if node.level else ""
            module = ".".join(x for x in (base, node.module) if x)
            found.update(f"{module}.{a.name}" if f"{module}.{a.name}" in modules else module for a in node.names)
        visit(node)

    visit(ast.parse(path.read_text(encoding="utf-8")))
    out = set()
    for target in found:
        while target and target not in modules:
            target = target.rpartition(".")[0]
        if target and target != name:
            out.add(target)
    return out


def _circles(graph: dict[str, set[str]]) -> list[set[str]]:
    """The strongly connected components of more than one module (Tarjan, iteratively)."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on_stack: set[str] = set()
    out = []
    for root in sorted(graph):
        if root in index:
            continue
        work = [(root, iter(sorted(graph[root])))]
        index[root] = low[root] = len(index)
        stack.append(root)
        on_stack.add(root)
        while work:
            node, children = work[-1]
            child = next(children, None)
            if child is not None:
                if child not in index:
                    index[child] = low[child] = len(index)
                    stack.append(child)
                    on_stack.add(child)
                    work.append((child, iter(sorted(graph.get(child, ())))))
                elif child in on_stack:
                    low[node] = min(low[node], index[child])
                continue
            work.pop()
            if work:
                low[work[-1][0]] = min(low[work[-1][0]], low[node])
            if low[node] == index[node]:
                component = set()
                while True:
                    member = stack.pop()
                    on_stack.discard(member)
                    component.add(member)
                    if member == node:
                        break
                if len(component) > 1:
                    out.append(component)
    return out


def test_no_import_circles():
    modules = {_module_name(p) for p in _files()}
    graph = {_module_name(p): _module_imports(p, modules) for p in _files()}
    circles = [sorted(c) for c in _circles(graph)]
    assert circles == [], f"modules that need each other (move what both need below them): {circles}"


def test_the_circle_check_finds_a_circle_and_skips_type_checking_imports(tmp_path):
    assert _circles({"a": {"b"}, "b": {"c"}, "c": {"a"}, "d": {"a"}}) == [{"a", "b", "c"}]
    assert _circles({"a": {"b"}, "b": set()}) == []
    source = PACKAGE / "recording" / "summary.py"  # imports the reader only for type checking
    assert "usdemo.recording.reader" not in _module_imports(source, {_module_name(p) for p in _files()})


def test_every_pytest_raises_names_the_error_it_expects():
    """A bare ``pytest.raises(ValueError)`` passes on any ValueError, the wrong one included."""
    bare = []
    for path in sorted(TESTS.rglob("*.py")):
        for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"))):
            if (isinstance(node, ast.Call) and isinstance(node.func, ast.Attribute) and node.func.attr == "raises"
                    and getattr(node.func.value, "id", None) == "pytest"
                    and not any(k.arg == "match" for k in node.keywords)):
                bare.append(f"{path.relative_to(TESTS).as_posix()}:{node.lineno}")
    assert bare == [], f"give these pytest.raises a match=: {bare}"
