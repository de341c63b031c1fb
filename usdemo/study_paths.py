"""Where things are in a study folder: the one rule that the label store and the study share.

It sits below both :mod:`usdemo.study` (which builds on the annotate package's roster)
and :mod:`usdemo.annotate.store` (which finds a recording's labels by it), so neither
needs the other to know where a recording's study is.
"""

from __future__ import annotations

import os
from pathlib import Path

STUDY_FILE = "study.json"
RECORDINGS_DIR = "recordings"


def default_study_root(recording: str | os.PathLike) -> Path:
    """Where a recording's labels and runs live when no study is named: the study that
    holds it (``<study>/recordings/x.h5`` with ``<study>/study.json``), else its folder."""
    folder = Path(recording).resolve().parent
    if folder.name == RECORDINGS_DIR and (folder.parent / STUDY_FILE).is_file():
        return folder.parent
    return folder
