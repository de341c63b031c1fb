"""Write the generated section of docs/performance.md from the JSON files in bench/results/.

    .venv/bin/python bench/perf_report.py [--results bench/results] [--doc docs/performance.md]

Reads what bench/acquire.py and bench/annotate.py wrote with ``--json``:
``acquire-replay-*.json`` (replay-card recordings, serial against parallel writer),
``acquire-paper.json`` (the paper's rates with clock faults: live against re-timed
timestamps) and ``annotate.json`` (step latencies per decoder), and replaces the text
between the ``perf-report`` markers. Every figure and every comparison sentence is
computed here from those files; each table names the commit and the load average of
its run.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np
from scipy import stats

ROOT = Path(__file__).resolve().parents[1]
START, END = "<!-- perf-report:start -->", "<!-- perf-report:end -->"
TARGET_P99_MS = 0.5
ANNOTATE_GOAL_MS = {"640x480": 8.0, "1920x1080": 16.0}


def _run_line(report: dict) -> str:
    m = report["machine"]
    dirty = " (with uncommitted changes)" if m.get("dirty") else ""
    return (f"Run of {m['time_utc']}, commit `{m['commit'][:10]}`{dirty}, {m['cores']} cores, "
            f"load average {m['loadavg'][0]:.2f} at the start")


def _pct(x: float) -> str:
    return f"{x * 100:.2f} %"


def _fraction(st: dict) -> tuple[int, float]:
    """(produced, recorded share), produced being at least recorded + the recorder's own drops."""
    produced = max(st["produced"], st["recorded"] + st["queue_drops"])
    return produced, (st["recorded"] / produced if produced else float("nan"))


def acquire_section(reports: list[dict]) -> list[str]:
    out = ["### Recording 1920x1080 from a replay card (`bench/acquire.py --replay`)", ""]
    out.append("Each probe recorded with both writer designs in turn, in the same run: `serial` compresses "
               "each frame inside h5py's write (holding the GIL), `parallel` in worker threads with direct "
               "chunk writes. A stream's share recorded is recorded / produced, produced being at least "
               "recorded + what the recorder dropped (counted); MB/s is what the file grew per second; the disk's "
               "raw speed was measured in the same run.")
    for report in reports:
        out += ["", _run_line(report) + f"; raw disk {report['disk_mb_per_s']:.0f} MB/s.", ""]
        out.append("| probe | writer | IMU + F/T | preview | video recorded | video queue drops | IMU | F/T "
                   "| MB/s (share of disk) | writer CPU | load after |")
        out.append("|---|---|---|---|---|---:|---|---|---|---:|---:|")
        for r in report["runs"]:
            v = r["streams"]["video"]
            v_produced, v_share = _fraction(v)
            imu = f"{_pct(_fraction(r['streams']['imu'])[1])} ({r['streams']['imu']['queue_drops']} dropped)" if "imu" in r["streams"] else "-"
            ft = f"{_pct(_fraction(r['streams']['ft'])[1])} ({r['streams']['ft']['queue_drops']} dropped)" if "ft" in r["streams"] else "-"
            out.append(f"| {r['probe']} | {r['writer']} | {'on' if r.get('sensors') else 'off'} "
                       f"| {'on' if r.get('preview') else 'off'} | {v['recorded']} / {v_produced} "
                       f"({_pct(v_share)}) | {v['queue_drops']} | {imu} | {ft} "
                       f"| {r['file_mb_per_s']:.0f} ({r['disk_fraction'] * 100:.0f} %) "
                       f"| {r['writer_cpu_share'] * 100:.0f} % of a core | {r['loadavg_after'][0]:.1f} |")
        out.append("")
        by = {(r["probe"], r["writer"]): r for r in report["runs"]}
        for (probe, writer), r in by.items():
            if writer != "parallel" or (probe, "serial") not in by:
                continue
            s = by[(probe, "serial")]
            fp, fs = _fraction(r["streams"]["video"])[1], _fraction(s["streams"]["video"])[1]
            whole = all(_fraction(st)[1] == 1.0 for st in r["streams"].values())
            out.append(f"- {probe}: the parallel writer recorded {_pct(fp)} of the frames, the serial one "
                       f"{_pct(fs)} in the same run ({'more' if fp > fs else 'not more'}); "
                       f"{'every stream complete' if whole else 'not every stream complete'} with the parallel writer.")
    return out


def timestamps_section(report: dict) -> list[str]:
    out = ["### Timestamps after re-timing (`bench/acquire.py --paper-only`)", "",
           "The paper's rates (video 640x480 @ 60, IMU 200 Hz, F/T 1000 Hz) with 100 ppm drift, 1 s offset and "
           "0.1-8 ms random delay injected into the IMU and F/T twins; error against the simulator's true "
           "times, live (as recorded) and after `usdemo retime` on the same file.", "",
           _run_line(report) + ".", "",
           "| stream | samples | live p50 / p99 (ms) | re-timed p50 / p99 (ms) | naive (receive time) p99 (ms) |",
           "|---|---:|---|---|---:|"]
    run = next(r for r in report["runs"] if r["probe"] == "paper rates")
    for name in ("imu", "ft"):
        st = run["streams"][name]
        out.append(f"| {name} | {st['recorded']} | {st['err_p50_ms']:.3f} / {st['err_p99_ms']:.3f} "
                   f"| {st['retimed_err_p50_ms']:.3f} / {st['retimed_err_p99_ms']:.3f} | {st['naive_p99_ms']:.1f} |")
    out.append("")
    for name in ("imu", "ft"):
        st = run["streams"][name]
        met = st["retimed_err_p99_ms"] <= TARGET_P99_MS
        spread = st["retimed_err_p99_ms"] - st["retimed_err_p50_ms"]
        line = (f"- {name}: p99 {st['err_p99_ms']:.3f} ms live, {st['retimed_err_p99_ms']:.3f} ms re-timed: "
                f"the goal p99 <= {TARGET_P99_MS} ms is {'met' if met else 'missed'} after re-timing")
        if spread < 0.25 * st["retimed_err_p50_ms"]:
            line += (f"; what remains is nearly constant (p99 - p50 = {spread:.3f} ms): the smallest transport "
                     "delay, which no clock fit can see (clock.md, the constant-latency caveat)")
        out.append(line + ".")
    return out


def annotate_section(report: dict) -> list[str]:
    out = ["### Annotation steps (`bench/annotate.py --json`)", "",
           f"Key press to frame painted, offscreen Qt, {report['busy']} CPU-bound process(es) running beside; "
           "decoders compared in the same run, in rounds of A B B A order with the steps pooled: `h5py-process` "
           "(the default: a helper process decoding through h5py, one RGB frame at a time), `process` "
           "(the helper process reading chunks directly and decompressing a batch in parallel threads, into "
           "Qt's RGB32 layout) and, where run, `chunks` (those threads in the GUI process itself).", "",
           _run_line(report) + ".", "",
           "| size | decoder | held 30/s p50 / p95 | back to back p50 / p95 | label p50 / p95 | random jump p50 / p95 | goal p95 |",
           "|---|---|---|---|---|---|---:|"]
    for r in report["runs"]:
        sc = r["scenarios"]
        cells = " | ".join(f"{sc[k]['p50_ms']:.1f} / {sc[k]['p95_ms']:.1f}" for k in ("held", "back_to_back", "label", "jump"))
        out.append(f"| {r['size']} | {r['decoder']} | {cells} | {ANNOTATE_GOAL_MS.get(r['size'], 16.0):g} ms |")
    out.append("")
    by = {(r["size"], r["decoder"]): r for r in report["runs"]}
    for size in ANNOTATE_GOAL_MS:
        new = by.get((size, "process"))
        if new is None:
            continue
        goal = ANNOTATE_GOAL_MS[size]
        for key, title in (("held", "arrow held"), ("jump", "random jumps")):
            p95 = new["scenarios"][key]["p95_ms"]
            line = f"- {size}, {title}: p95 {p95:.1f} ms with `process` ({'within' if p95 <= goal else 'over'} the {goal:g} ms goal)"
            old = by.get((size, "h5py-process"))
            if old is not None:
                a, b = new["scenarios"][key]["wall_ms"], old["scenarios"][key]["wall_ms"]
                u = stats.mannwhitneyu(a, b, alternative="two-sided")
                faster = "shorter" if np.median(a) < np.median(b) else "longer"
                verdict = (f"`process` steps are {faster} (median {np.median(a):.1f} against {np.median(b):.1f} ms)"
                           if u.pvalue < 0.05 else "the step times do not differ significantly")
                line += (f", against {old['scenarios'][key]['p95_ms']:.1f} ms with `h5py-process`; {verdict} "
                         f"(Mann-Whitney U, n = {len(a)} and {len(b)}, p = {u.pvalue:.2g})")
            out.append(line + ".")
    return out


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--results", type=Path, default=ROOT / "bench" / "results")
    ap.add_argument("--doc", type=Path, default=ROOT / "docs" / "performance.md")
    args = ap.parse_args()
    lines = [START, "", "*Generated by `bench/perf_report.py` from the JSON files in `bench/results/`; "
             "do not edit by hand.*", ""]
    replay = [json.loads(p.read_text()) for p in sorted(args.results.glob("acquire-replay-*.json"))]
    if replay:
        lines += acquire_section(replay) + [""]
    paper = args.results / "acquire-paper.json"
    if paper.exists():
        lines += timestamps_section(json.loads(paper.read_text())) + [""]
    annotate = args.results / "annotate.json"
    if annotate.exists():
        lines += annotate_section(json.loads(annotate.read_text())) + [""]
    lines.append(END)
    text = args.doc.read_text(encoding="utf-8")
    block = "\n".join(lines)
    if START in text and END in text:
        head, rest = text.split(START, 1)
        text = head + block + rest.split(END, 1)[1]
    else:
        text = text.rstrip("\n") + "\n\n## Recording at 1080p, annotation steps, timestamps\n\n" + block + "\n"
    args.doc.write_text(text, encoding="utf-8")
    print(f"wrote {args.doc}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
