"""Recordings that any HDF5 tool opens, and what a reader needs for each video filter.

usdemo's default video filter (lz4) comes from hdf5plugin; MATLAB, HDFView and other
HDF5 programs read it only with the filter plugin installed (``HDF5_PLUGIN_PATH``).
:func:`export_h5` writes a copy whose video uses gzip, which every HDF5 build has,
through :func:`usdemo.recording.rewrite` (the copy ``usdemo recover --to`` makes).
"""

from __future__ import annotations

from pathlib import Path

from usdemo.jobs import Job, Progress

PORTABLE_FILTER = "gzip-1"

# filter name prefix -> (HDF5 filter id, what a reader needs)
_NEEDS = {
    "none": (None, "nothing: plain HDF5"),
    "gzip": (1, "nothing: gzip (deflate) is built into every HDF5"),
    "lzf": (32000, "h5py (or PyTables): LZF ships with them, not with other HDF5 tools"),
    "lz4": (32004, "hdf5plugin (Python: `import hdf5plugin`) or the HDF5 LZ4 filter plugin on HDF5_PLUGIN_PATH"),
    "zstd": (32015, "hdf5plugin (Python: `import hdf5plugin`) or the HDF5 Zstandard filter plugin on HDF5_PLUGIN_PATH"),
    "blosc": (32001, "hdf5plugin (Python: `import hdf5plugin`) or the HDF5 Blosc filter plugin on HDF5_PLUGIN_PATH"),
}


def reader_needs(compression: str | None) -> dict:
    """``{"filter", "hdf5_filter_id", "needs", "portable"}`` for a video filter name."""
    name = (compression or "none").lower()
    key = next((k for k in ("blosc", "gzip", "zstd", "lzf", "lz4", "none") if name.startswith(k)), None)
    if key is None:
        return {"filter": name, "hdf5_filter_id": None, "needs": "an HDF5 filter plugin for it", "portable": False}
    fid, needs = _NEEDS[key]
    return {"filter": name, "hdf5_filter_id": fid, "needs": needs, "portable": key in ("none", "gzip")}


def export_h5(recording, out, *, compression: str = PORTABLE_FILTER) -> Job[Path]:
    """Job: copy ``recording`` to the new file ``out`` with its video re-encoded by ``compression``."""
    from usdemo.recording import Recording, rewrite
    from usdemo.recording.compression import canonical_name

    name = canonical_name(compression)
    yield Progress("prepare", stage="copy", message=f"copying {recording} with video filter {name}")
    rewrite(recording, out, compression=name)
    with Recording.open(out) as rec:
        frames = rec.n_frames
    need = reader_needs(name)
    message = f"wrote {out}: {frames} frames, video filter {name}; a reader needs {need['needs']}"
    yield Progress("done", message=message, result=Path(out))
    return Path(out)
