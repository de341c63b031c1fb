"""What ``usdemo info`` shows about a recording, as a plain dict (JSON-ready)."""

from __future__ import annotations

from collections import Counter
from typing import TYPE_CHECKING

import numpy as np

if TYPE_CHECKING:
    from usdemo.recording.reader import Recording, Stream

# A sample interval longer than this many nominal periods counts as a gap: the rule the
# video drivers use for dropped frames (usdemo.acquire.frame_queue.FrameGapDetector).
GAP_PERIODS = 1.5


def stream_summary(stream: "Stream") -> dict:
    t = np.sort(stream.t_ns)
    n = len(t)
    duration_s = float(t[-1] - t[0]) * 1e-9 if n > 1 else 0.0
    rate = (n - 1) / duration_s if duration_s > 0 else 0.0
    nominal = stream.nominal_rate_hz
    dt = np.diff(t)
    if nominal > 0:
        period_ns = 1e9 / nominal
    else:
        period_ns = float(np.median(dt)) if len(dt) else 0.0
    gaps = dt[dt > GAP_PERIODS * period_ns] if period_ns > 0 else dt[:0]
    return {
        "count": n,
        "first_s": float(t[0]) * 1e-9 if n else None,
        "last_s": float(t[-1]) * 1e-9 if n else None,
        "duration_s": duration_s,
        "rate_hz": rate,
        "nominal_rate_hz": nominal,
        "rate_ratio": rate / nominal if nominal > 0 else None,
        "gaps": {
            "count": int(len(gaps)),
            "largest_s": float(gaps.max()) * 1e-9 if len(gaps) else 0.0,
            # Samples the gaps should have held at the nominal rate.
            "missing_estimate": int(np.sum(np.round(gaps / period_ns) - 1)) if len(gaps) else 0,
        },
        "source": stream.attrs.get("source", ""),
        "units": stream.attrs.get("units", ""),
        "shape": list(stream.data.shape[1:]),
        "optional": stream.optional,
    }


def summarize(rec: "Recording") -> dict:
    streams = {name: stream_summary(rec.stream(name)) for name in rec.streams}
    counters = rec.counters
    for name, info in streams.items():
        info["counters"] = counters.get(name, {})
    firsts = [s["first_s"] for s in streams.values() if s["first_s"] is not None]
    lasts = [s["last_s"] for s in streams.values() if s["last_s"] is not None]
    events = rec.events
    meta_keys = ("session_id", "subject", "operator", "notes", "created_utc", "format_version", "software_version")
    return {
        "path": str(rec.path),
        **{k: rec.attrs.get(k) for k in meta_keys},
        "complete": rec.complete,
        "live": rec.live,
        "duration_s": (max(lasts) - min(firsts)) if firsts else 0.0,
        "frame_shape": list(rec.frame_shape) if rec.frame_shape else None,
        "compression": rec.stream("video").attrs.get("compression") if "video" in rec.streams else None,
        "streams": streams,
        "events": {"count": len(events), "by_kind": dict(Counter(e.kind for e in events))},
        "markers": [{"t_s": e.t_ns * 1e-9, "text": e.detail} for e in events if e.kind == "marker"],
        "simulated": rec.simulated,
    }
