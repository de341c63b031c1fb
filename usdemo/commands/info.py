"""``usdemo info``: what a recording holds, and whether anything is missing from it."""

from __future__ import annotations

import json
import sys

from usdemo.errors import UsdemoError


def _fmt_stream(name: str, s: dict) -> list[str]:
    ratio = s.get("rate_ratio")
    ratio_txt = f" ({ratio * 100:.1f}% of nominal)" if ratio is not None else ""
    lines = [
        f"  {name:<6} {s['count']:>9} samples  {s['duration_s']:8.2f} s  "
        f"{s['rate_hz']:8.2f} Hz of {s['nominal_rate_hz']:g} Hz{ratio_txt}  shape {tuple(s['shape'])}"
    ]
    gaps = s["gaps"]
    c = s.get("counters", {})
    lost = c.get("dropped", 0)
    detail = [f"gaps {gaps['count']}"]
    if gaps["count"]:
        detail.append(f"largest {gaps['largest_s'] * 1e3:.1f} ms, ~{gaps['missing_estimate']} samples missing")
    detail.append(f"dropped {lost}")
    for key in ("duplicates", "reordered", "crc_errors", "reconnects"):
        if c.get(key):
            detail.append(f"{key.replace('_', ' ')} {c[key]}")
    lines.append("         " + ", ".join(detail))
    if s.get("source"):
        lines.append(f"         source {s['source']}")
    return lines


def format_summary(summary: dict) -> str:
    lines = [summary["path"]]
    state = "complete" if summary.get("complete") else ("being written" if summary.get("live") else "INCOMPLETE (not closed: writer crashed?)")
    lines.append(f"  session  {summary.get('session_id')}  ({state})")
    lines.append(f"  subject  {summary.get('subject')}   operator {summary.get('operator') or '-'}")
    lines.append(f"  created  {summary.get('created_utc')}   format v{summary.get('format_version')}, "
                 f"{summary.get('software_version')}")
    if summary.get("notes"):
        lines.append(f"  notes    {summary['notes']}")
    shape = summary.get("frame_shape")
    comp = summary.get("compression")
    lines.append(f"  duration {summary['duration_s']:.2f} s"
                 + (f"   frames {shape[1]}x{shape[0]}" if shape else "")
                 + (f"   compression {comp}" if comp else ""))
    reader = summary.get("video_reader")
    if reader:
        lines.append(f"  reading  video filter {reader['filter']}: needs {reader['needs']}"
                     + ("" if reader["portable"] else f"; `usdemo export h5 {summary['path']} COPY.h5 --portable` "
                        "writes a gzip copy any HDF5 tool reads"))
    lines.append("  streams:")
    for name, s in summary["streams"].items():
        lines.extend(_fmt_stream(name, s))
    absent = [what for what, name in (("probe pose (imu)", "imu"), ("force (ft)", "ft")) if name not in summary["streams"]]
    if absent and "video" in summary["streams"]:
        lines.append(f"  no {' or '.join(absent)}: frames can be viewed and labelled; training needs pose and force")
    ev = summary["events"]
    kinds = ", ".join(f"{k} {v}" for k, v in sorted(ev["by_kind"].items()))
    lines.append(f"  events   {ev['count']}" + (f" ({kinds})" if kinds else ""))
    for m in summary.get("markers", []):
        lines.append(f"  marker   {m['t_s']:8.2f} s  {m['text']}")
    if summary.get("simulated"):
        lines.append("  simulated: ground truth under /sim")
    return "\n".join(lines)


def run(args) -> int:
    from usdemo.interop.portable import reader_needs
    from usdemo.recording import Recording
    from usdemo.recording.summary import summarize

    summaries, failed = [], []
    for path in args.files:
        try:
            with Recording.open(path) as rec:
                summary = summarize(rec)
            if summary.get("compression") is not None:
                summary["video_reader"] = reader_needs(summary["compression"])
            summaries.append(summary)
        except UsdemoError as exc:
            if len(args.files) == 1:
                raise
            failed.append(str(exc))
    if args.json:
        print(json.dumps(summaries[0] if len(args.files) == 1 else summaries, indent=2, default=str))
    else:
        print("\n\n".join(format_summary(s) for s in summaries))
    for msg in failed:
        print(f"usdemo: {msg}", file=sys.stderr)
    return 2 if failed else 0
