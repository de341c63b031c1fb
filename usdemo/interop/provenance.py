"""Where an import came from, said without naming it: a SHA-256 of the source's bytes.

File names from PACS exports and bag folders are often a patient's name, ID or birth
date, so no part of a source's path is stored; its hash identifies the exact bytes.
"""

from __future__ import annotations

import hashlib
from pathlib import Path


def _update(digest, path: Path) -> None:
    with open(path, "rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            digest.update(block)


def file_sha256(path) -> str:
    """The hex SHA-256 of a file's bytes."""
    digest = hashlib.sha256()
    _update(digest, Path(path))
    return digest.hexdigest()


def source_sha256(path) -> str:
    """A file's SHA-256, or for a folder (a ROS 2 bag) the SHA-256 of its files' bytes in
    the order of their sorted relative names (the names themselves are not hashed in)."""
    path = Path(path)
    if path.is_file():
        return file_sha256(path)
    digest = hashlib.sha256()
    for f in sorted(p for p in path.rglob("*") if p.is_file()):
        _update(digest, f)
    return digest.hexdigest()
