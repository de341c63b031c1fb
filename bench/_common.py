"""What every benchmark script starts with: this checkout first on sys.path, its commit, the machine.

The scripts run as ``python bench/NAME.py``, so the bench folder is first on sys.path and
``from _common import ROOT, git_commit, machine`` finds this file. Importing it puts the
checkout's root before any installed usdemo: a script measures the code beside it,
whatever the virtual environment was installed from.
"""

from __future__ import annotations

import os
import subprocess
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))


def _git(root: Path, *args: str) -> str:
    return subprocess.run(["git", "-C", str(root), *args], capture_output=True, text=True, check=True).stdout.strip()


def git_commit(paths: tuple[str, ...] = (), root: Path = ROOT) -> dict:
    """``{"commit": HEAD, "dirty": tracked files under paths (all, if none) differ from it}``;
    ``{"commit": "unknown", "dirty": True}`` where git cannot say. Take it before the script
    writes anything tracked (pictures, docs), or its own output makes the tree dirty."""
    try:
        commit = _git(root, "rev-parse", "HEAD")
        dirty = bool(_git(root, "status", "--porcelain", "--untracked-files=no", "--", *paths))
    except (OSError, subprocess.CalledProcessError):
        return {"commit": "unknown", "dirty": True}
    return {"commit": commit, "dirty": dirty}


def commit_label(paths: tuple[str, ...] = (), root: Path = ROOT) -> str:
    """The commit as one string, ``+dirty`` appended where tracked files differ from it."""
    found = git_commit(paths, root)
    if found["commit"] == "unknown":
        return "unknown"
    return found["commit"] + ("+dirty" if found["dirty"] else "")


def machine(root: Path = ROOT) -> dict:
    """Where and when: the commit measured (of ``root``, by default this checkout), cores and the load average now."""
    # results files the benchmarks themselves write are not code: they do not make it dirty
    return {**git_commit((".", ":!bench/results"), root), "cores": os.cpu_count(), "loadavg": list(os.getloadavg()),
            "time_utc": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime())}
