"""What a usdemo recording (format v1) contains: names, dtypes, shapes, defaults.

The writer builds files from these tables and the reader checks files against them;
docs/recording-format.md is the prose version.
"""

from __future__ import annotations

import dataclasses
import json
from typing import Any

import numpy as np

FORMAT = "usdemo.recording"
FORMAT_VERSION = 1

# The three streams of the paper's rig and the name of each one's sample dataset.
KNOWN_STREAMS: dict[str, dict[str, Any]] = {
    "video": {"data_name": "frames", "dtype": "uint8", "nominal_rate_hz": 30.0, "units": "RGB uint8"},
    "imu": {
        "data_name": "quat_wxyz",
        "dtype": "float32",
        "shape": (4,),
        "nominal_rate_hz": 200.0,
        "units": "unit quaternion w,x,y,z: rotation from the probe frame to the IMU reference frame",
    },
    "ft": {
        "data_name": "wrench",
        "dtype": "float32",
        "shape": (6,),
        "nominal_rate_hz": 1000.0,
        "units": "Fx,Fy,Fz in N; Tx,Ty,Tz in N*m; probe frame, +z pressing into the skin",
    },
}

# Integer counters every stream carries (``/<stream>/counters``); "written" is kept by
# the writer itself, the others come from the driver (usdemo.acquire.device.DeviceStats).
COUNTER_NAMES = ("received", "written", "dropped", "gaps", "duplicates", "reordered", "crc_errors", "resyncs", "reconnects")

# Fixed-size fields: variable-length strings live in HDF5's global heap, which SWMR
# readers cannot be relied on to see consistently while the file grows.
EVENT_KIND_BYTES = 24
EVENT_DETAIL_BYTES = 232
EVENT_DTYPE = np.dtype([("t_ns", "<i8"), ("kind", f"S{EVENT_KIND_BYTES}"), ("detail", f"S{EVENT_DETAIL_BYTES}")])

# An int64 ``device_t`` column (integer device clocks: microseconds, sequence numbers,
# OpenIGTLink ns since 1970, which float64 would round to 256 ns) marks "no device time"
# with this; float64 columns (older files, clocks in fractional units) use NaN.
DEVICE_T_MISSING = np.iinfo(np.int64).min

# Per-frame ground truth the phantom writes under /sim/video/ (name: dtype, per-frame shape).
SIM_FRAME_TRUTH: dict[str, tuple[str, tuple[int, ...]]] = {
    "q_star": ("float32", ()),
    "label": ("uint8", ()),
    "offset_mm": ("float32", (2,)),
}

# Root attributes every v1 file has (besides the ones below the version check).
REQUIRED_ROOT_ATTRS = ("session_id", "created_utc", "subject", "t0_monotonic_ns", "t0_utc_ns", "streams")
RESERVED_ROOT_ATTRS = frozenset(
    REQUIRED_ROOT_ATTRS
    + ("format", "format_version", "operator", "notes", "software_version", "h5py_version", "hdf5_version", "clock", "clock_utc_uncertainty_ns")
)

_SPEC_KEYS = {
    "nominal_rate_hz", "source", "units", "has_recv", "has_device_t", "has_seq",
    "shape", "dtype", "device_t_dtype", "attrs", "counters",
}  # fmt: skip


@dataclasses.dataclass(frozen=True)
class StreamSpec:
    """How one stream is laid out in the file."""

    name: str
    data_name: str
    dtype: np.dtype
    shape: tuple[int, ...]  # per-sample shape
    nominal_rate_hz: float
    source: str = ""
    units: str = ""
    has_recv: bool = False
    has_device_t: bool = False
    has_seq: bool = False
    device_t_dtype: np.dtype = np.dtype("float64")  # float64 holds u32/u48 device counters exactly
    attrs: dict[str, Any] = dataclasses.field(default_factory=dict)
    counters: tuple[str, ...] = COUNTER_NAMES

    @property
    def sample_bytes(self) -> int:
        return int(self.dtype.itemsize * int(np.prod(self.shape, dtype=np.int64)))

    def rows_per_chunk(self) -> int:
        """About four seconds of samples per chunk, as a power of two in [64, 32768].

        Reading a whole stream costs per chunk: 4096-row chunks read an hour of 1 kHz
        force twice as fast as 1024-row ones. A SWMR flush rewrites only the last,
        partly filled chunk (under 1 MiB even at 7 kHz).
        """
        want = max(64, min(32768, int(4 * self.nominal_rate_hz)))
        return 1 << (want - 1).bit_length()

    def data_rows_per_chunk(self) -> int:
        # One frame per chunk: a frame is read without decoding its neighbours.
        return 1 if self.name == "video" else self.rows_per_chunk()


def resolve_streams(frame_shape: tuple[int, int] | None, streams: dict[str, dict] | None) -> dict[str, StreamSpec]:
    """Turn the writer's ``frame_shape`` and ``streams`` arguments into specs.

    ``streams=None`` means the rig's usual three (video only with a frame shape).
    Unknown stream names need ``shape`` and ``dtype``; a typo in a key is an error,
    not silently ignored.
    """
    if streams is None:
        streams = {name: {} for name in ("video", "imu", "ft") if name != "video" or frame_shape is not None}
    streams = dict(streams)
    if frame_shape is not None:
        streams = {"video": streams.pop("video", {}), **streams}
    elif "video" in streams:
        raise ValueError("a video stream needs frame_shape=(H, W)")
    specs = {}
    for name, given in streams.items():
        unknown = set(given) - _SPEC_KEYS
        if unknown:
            raise ValueError(f"stream {name!r}: unknown spec keys {sorted(unknown)}; known: {sorted(_SPEC_KEYS)}")
        if not name.isidentifier() or name == "sim":
            raise ValueError(f"stream name {name!r} must be an identifier other than 'sim'")
        base = dict(KNOWN_STREAMS.get(name, {"data_name": "data"}))
        if name == "video":
            h, w = (int(v) for v in frame_shape)
            if h <= 0 or w <= 0:
                raise ValueError(f"frame_shape must be positive (H, W), got {frame_shape}")
            base["shape"] = (h, w, 3)
        if name not in KNOWN_STREAMS and ("shape" not in given or "dtype" not in given):
            raise ValueError(f"stream {name!r} is not one of {sorted(KNOWN_STREAMS)}: give its 'shape' and 'dtype'")
        if name in KNOWN_STREAMS and ("shape" in given or "dtype" in given):
            raise ValueError(f"stream {name!r} has a fixed layout; 'shape' and 'dtype' cannot be changed")
        merged = base | given
        extra = tuple(c for c in merged.get("counters", ()) if c not in COUNTER_NAMES)
        rate = float(merged["nominal_rate_hz"]) if "nominal_rate_hz" in merged else 0.0
        if not np.isfinite(rate) or rate < 0:
            raise ValueError(f"stream {name!r}: nominal_rate_hz must be >= 0, got {rate}")
        specs[name] = StreamSpec(
            name=name,
            data_name=merged["data_name"],
            dtype=np.dtype(merged["dtype"]),
            shape=tuple(int(v) for v in merged["shape"]),
            nominal_rate_hz=rate,
            source=str(merged.get("source", "")),
            units=str(merged.get("units", "")),
            has_recv=bool(merged.get("has_recv", False)),
            has_device_t=bool(merged.get("has_device_t", False)),
            has_seq=bool(merged.get("has_seq", False)),
            device_t_dtype=np.dtype(merged.get("device_t_dtype", "float64")),
            attrs=dict(merged.get("attrs", {})),
            counters=COUNTER_NAMES + extra,
        )
    return specs


def attr_value(value: Any) -> Any:
    """An attribute value h5py stores natively, else its JSON text."""
    if isinstance(value, (str, bool, int, float, np.integer, np.floating, np.bool_)):
        return value
    if isinstance(value, np.ndarray) and value.dtype.kind in "biuf":
        return value
    return json.dumps(value)


def read_attr(value: Any) -> Any:
    """An HDF5 attribute as a plain Python value (bytes -> str, numpy scalar -> Python)."""
    if isinstance(value, bytes):
        return value.decode("utf-8", "replace")
    if isinstance(value, np.ndarray):
        if value.dtype.kind in "OSU":
            return [read_attr(v) for v in value.tolist()]
        return value
    if isinstance(value, np.generic):
        return value.item()
    return value
