"""bench/_common.py: the benchmark scripts' one set-up (this checkout first, its commit, the machine)."""

import ast
import importlib.util
import subprocess
from pathlib import Path

BENCH = Path(__file__).resolve().parents[1] / "bench"
# converted with the work on main (issue 23); take them out when that lands
NOT_YET: set[str] = set()


def _common():
    spec = importlib.util.spec_from_file_location("bench_common_under_test", BENCH / "_common.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def _scripts():
    return [p for p in sorted(BENCH.glob("*.py")) if p.name != "_common.py" and p.name not in NOT_YET]


def test_every_bench_script_takes_its_set_up_from_the_shared_module():
    repeated = {}
    for path in _scripts():
        source = path.read_text(encoding="utf-8")
        tree = ast.parse(source)
        imports_common = any(
            (isinstance(n, ast.ImportFrom) and n.module == "_common")
            or (isinstance(n, ast.Import) and any(a.name == "_common" for a in n.names)) for n in tree.body)
        own = [what for what, found in (
            ("no import of _common", not imports_common),
            ("ROOT = ...", any(isinstance(n, ast.Assign) and any(getattr(t, "id", None) == "ROOT" for t in n.targets)
                               for n in tree.body)),
            ("sys.path.insert of the checkout", "parents[1]))" in source or "sys.path.insert(0, str(ROOT))" in source),
            ("its own git call", '"rev-parse"' in source or '"describe"' in source),
            ("bench.guide_eval's helpers", "from bench.guide_eval" in source)) if found]
        if own:
            repeated[path.name] = own
    assert repeated == {}, f"take these from bench/_common.py: {repeated}"


def _git(repo: Path, *args: str) -> str:
    return subprocess.run(["git", "-C", str(repo), "-c", "user.name=t", "-c", "user.email=t@t", *args],
                          capture_output=True, text=True, check=True).stdout.strip()


def test_git_commit_says_the_commit_and_whether_the_named_paths_changed(tmp_path):
    common = _common()
    _git(tmp_path, "init", "-q")
    for name in ("code.py", "notes.txt"):
        (tmp_path / name).write_text("1\n")
    _git(tmp_path, "add", ".")
    _git(tmp_path, "commit", "-qm", "one")
    head = _git(tmp_path, "rev-parse", "HEAD")
    assert common.git_commit(root=tmp_path) == {"commit": head, "dirty": False}
    assert common.commit_label(root=tmp_path) == head
    (tmp_path / "notes.txt").write_text("2\n")
    (tmp_path / "untracked.py").write_text("new\n")  # untracked files do not count
    assert common.git_commit(root=tmp_path) == {"commit": head, "dirty": True}
    assert common.git_commit(("code.py",), root=tmp_path) == {"commit": head, "dirty": False}
    assert common.commit_label(root=tmp_path) == head + "+dirty"


def test_outside_a_repository_the_commit_is_unknown(tmp_path):
    common = _common()
    assert common.git_commit(root=tmp_path) == {"commit": "unknown", "dirty": True}
    assert common.commit_label(root=tmp_path) == "unknown"


def test_machine_does_not_count_the_benchmarks_own_results_as_code(tmp_path):
    common = _common()
    written = "bench/results/acquire.json"
    _git(tmp_path, "init", "-q")
    (tmp_path / written).parent.mkdir(parents=True)
    (tmp_path / written).write_text("{}\n")
    _git(tmp_path, "add", ".")
    _git(tmp_path, "commit", "-qm", "one")
    (tmp_path / written).write_text('{"new": 1}\n')
    facts = common.machine(tmp_path)
    assert facts["dirty"] is False and facts["commit"] == _git(tmp_path, "rev-parse", "HEAD")
    assert set(facts) == {"commit", "dirty", "cores", "loadavg", "time_utc"}
