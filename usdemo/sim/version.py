"""The phantom's version: a digest of everything that decides what it simulates.

It changes whenever the phantom's code or parameters change (every module of
``usdemo/sim`` outside the device twins, whose presets and constants live in that
code), so a recording, a cache or a results file can say which phantom made it and a
stale one can be told apart (docs/results.md).
"""

from __future__ import annotations

import functools
import hashlib
from pathlib import Path

_SIM = Path(__file__).resolve().parent


@functools.lru_cache(maxsize=1)
def phantom_version() -> str:
    """12 hex digits of the SHA-256 over the phantom's source files (sorted by name)."""
    h = hashlib.sha256()
    for path in sorted(_SIM.glob("*.py")):
        h.update(path.name.encode() + b"\0" + path.read_bytes() + b"\0")
    return h.hexdigest()[:12]
