"""A study folder: the recordings of a project, their labels and the model runs.

Layout (created on demand)::

    STUDY/
      study.json        name, created, format version, and the roster of annotators
                        and adjudicators (usdemo.annotate.roster) once one is made
      recordings/       one HDF5 file per scanning session (never modified)
      labels/           per recording (by session id) each annotator's journal and the merge
      runs/             model training runs (checkpoints, metrics)

The GUI remembers the studies a user opened (``recent_studies``) in a small JSON file
in the user's config folder; the core never touches Qt settings.
"""

from __future__ import annotations

import datetime as _dt
import json
import os
import re
from pathlib import Path

from usdemo.errors import ConfigError
from usdemo.study_paths import STUDY_FILE, default_study_root  # noqa: F401  (default_study_root: part of this API)

STUDY_FORMAT = "usdemo.study"
MAX_RECENT = 10


def _config_dir() -> Path:
    base = os.environ.get("USDEMO_CONFIG_DIR") or os.environ.get("XDG_CONFIG_HOME") or str(Path.home() / ".config")
    path = Path(base)
    return path if os.environ.get("USDEMO_CONFIG_DIR") else path / "usdemo"


class Study:
    def __init__(self, root: str | Path):
        self.root = Path(root).expanduser().resolve()

    # -- opening -------------------------------------------------------------------------
    @classmethod
    def open(cls, root: str | Path, create: bool = True) -> "Study":
        """Open a study folder, creating its layout when ``create`` (the default)."""
        study = cls(root)
        meta = study.root / STUDY_FILE
        if study.root.exists() and not study.root.is_dir():
            raise ConfigError(f"{study.root}: is a file, not a study folder; choose a folder")
        if meta.exists():
            try:
                info = json.loads(meta.read_text(encoding="utf-8"))
            except (OSError, ValueError) as exc:  # ValueError: bad JSON or bytes that are not UTF-8
                raise ConfigError(f"{meta}: unreadable study file ({exc}); restore it or delete it to start afresh") from None
            if not isinstance(info, dict) or info.get("format") != STUDY_FORMAT:
                raise ConfigError(f"{meta}: not a usdemo study file")
        elif create:
            study.root.mkdir(parents=True, exist_ok=True)
            info = {"format": STUDY_FORMAT, "version": 1, "name": study.root.name,
                    "created_utc": _dt.datetime.now(_dt.timezone.utc).isoformat(timespec="seconds")}
            tmp = meta.with_suffix(".json.tmp")
            try:
                tmp.write_text(json.dumps(info, indent=2) + "\n", encoding="utf-8")
                os.replace(tmp, meta)
            except OSError as exc:
                from usdemo.errors import describe

                raise ConfigError(f"{study.root}: cannot make a study here: {describe(exc)}") from None
        else:
            raise ConfigError(f"{study.root}: not a usdemo study (no {STUDY_FILE}); create one with `usdemo gui --study DIR`")
        for sub in (study.recordings_dir, study.labels_dir, study.runs_dir):
            try:
                sub.mkdir(parents=True, exist_ok=True)
            except OSError as exc:  # a read-only study still opens (to look at); the window says it is read-only
                from usdemo.errors import READ_ONLY

                if exc.errno not in READ_ONLY:
                    raise
        remember_study(study.root)
        return study

    @property
    def name(self) -> str:
        return self.root.name

    def read_only(self) -> str | None:
        """Why nothing can be saved into this study (one line saying what to do), or None when it is writable.

        Tried, not guessed from permission bits: a file is made and removed in each folder the study writes.
        """
        import tempfile

        from usdemo.errors import READ_ONLY

        for folder in (self.recordings_dir, self.labels_dir, self.runs_dir):
            try:
                with tempfile.TemporaryFile(dir=folder):
                    pass
            except OSError as exc:
                if exc.errno in READ_ONLY:
                    return (f"this study is read-only: nothing can be saved in {self.root} (recordings, labels, runs); "
                            "open a study in a folder you can write to (Study > Open study…), or make this one writable")
        return None

    @property
    def recordings_dir(self) -> Path:
        return self.root / "recordings"

    @property
    def labels_dir(self) -> Path:
        return self.root / "labels"

    @property
    def runs_dir(self) -> Path:
        return self.root / "runs"

    # -- the roster ------------------------------------------------------------------------
    def _info(self) -> dict:
        try:
            return json.loads((self.root / STUDY_FILE).read_text(encoding="utf-8"))
        except (OSError, json.JSONDecodeError) as exc:
            raise ConfigError(f"{self.root / STUDY_FILE}: unreadable study file ({exc}); restore it") from None

    def roster(self):
        """Who labels this study and in which role (a Roster), or None for a study made without one."""
        from usdemo.annotate.roster import Roster

        record = self._info().get("roster")
        return None if record is None else Roster.from_record(record)

    def save_roster(self, roster) -> None:
        """Write ``roster`` into study.json (atomically; the other keys are kept)."""
        info = self._info()
        info["roster"] = roster.to_record()
        meta = self.root / STUDY_FILE
        tmp = meta.with_suffix(".json.tmp")
        tmp.write_text(json.dumps(info, indent=2) + "\n", encoding="utf-8")
        os.replace(tmp, meta)

    # -- recordings ------------------------------------------------------------------------
    def recordings(self) -> list[Path]:
        """The study's recordings, oldest first (names carry their start time)."""
        return sorted(p for p in self.recordings_dir.glob("*.h5") if p.is_file())

    def new_recording_path(self, subject: str, when: _dt.datetime | None = None) -> Path:
        """A unique file name: ``<subject>_<YYYYmmdd-HHMMSS>[-N].h5`` in recordings/."""
        when = when or _dt.datetime.now()
        safe = re.sub(r"[^A-Za-z0-9_-]+", "-", subject).strip("-") or "subject"
        stem = f"{safe}_{when:%Y%m%d-%H%M%S}"
        path = self.recordings_dir / f"{stem}.h5"
        n = 1
        while path.exists():
            n += 1
            path = self.recordings_dir / f"{stem}-{n}.h5"
        return path

    def __repr__(self) -> str:
        return f"Study({str(self.root)!r})"


def _recent_file() -> Path:
    return _config_dir() / "recent.json"


def recent_studies() -> list[Path]:
    """Studies opened before, most recent first; ones that no longer exist are skipped."""
    try:
        items = json.loads(_recent_file().read_text(encoding="utf-8"))
    except (OSError, ValueError):  # a damaged list is forgotten, never a reason not to start
        return []
    if not isinstance(items, list):
        return []
    return [Path(p) for p in items if isinstance(p, str) and _is_study(p)]


def _is_study(path: str) -> bool:
    try:
        return (Path(path) / STUDY_FILE).exists()
    except (OSError, ValueError):  # e.g. an embedded NUL in a hand-edited list
        return False


def remember_study(root: Path) -> None:
    items = [str(root)] + [str(p) for p in recent_studies() if Path(p) != root]
    path = _recent_file()
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        tmp = path.with_suffix(".tmp")
        tmp.write_text(json.dumps(items[:MAX_RECENT], indent=1), encoding="utf-8")
        os.replace(tmp, path)
    except OSError:
        pass  # a read-only home must not stop anybody from working


# -- what changed in a study folder ------------------------------------------------------------
CHANGE_KINDS = ("recordings", "labels", "merges", "runs", "study")


def _stats(paths) -> tuple:
    out = []
    for path in paths:
        try:
            st = path.stat()
        except OSError:  # removed between the listing and the stat
            continue
        out.append((path.as_posix(), st.st_size, st.st_mtime_ns))
    return tuple(sorted(out))


def _files(folder: Path, depth: int) -> list[Path]:
    """The files under ``folder`` at most ``depth`` levels down (a run's epochs or an ablation's folds)."""
    found, level = [], [folder]
    for _ in range(depth + 1):
        below = []
        for d in level:
            try:
                with os.scandir(d) as it:
                    for entry in it:
                        if entry.is_dir(follow_symlinks=False):
                            below.append(Path(entry.path))
                        elif entry.is_file():
                            found.append(Path(entry.path))
            except OSError:
                continue
        level = below
    return found


def folder_state(study: Study) -> dict[str, tuple]:
    """Per kind of change (CHANGE_KINDS), the names, sizes and times of the files that make it: two
    states differ in a kind exactly when something of that kind was written. Cheap (stat calls only);
    called off the GUI thread by the window's study watcher, for this window's writes and other processes'."""
    labels = _files(study.labels_dir, 2)
    return {
        "recordings": _stats(study.recordings_dir.glob("*.h5")),
        "labels": _stats(p for p in labels if p.suffix == ".jsonl"),
        "merges": _stats(p for p in labels if p.name.startswith("merged.")),
        "runs": _stats(p for p in _files(study.runs_dir, 4) if p.suffix in (".json", ".csv", ".pt", ".png")),
        "study": _stats([study.root / STUDY_FILE]),
    }


def changed_kinds(before: dict[str, tuple], after: dict[str, tuple]) -> frozenset[str]:
    return frozenset(k for k in CHANGE_KINDS if before.get(k) != after.get(k))
