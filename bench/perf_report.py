"""Write the generated section of docs/performance.md from the JSON files in bench/results/.

    .venv/bin/python bench/perf_report.py [--results bench/results] [--doc docs/performance.md]

Reads what bench/acquire.py and bench/annotate.py wrote with ``--json``:
``acquire-replay-*.json`` (replay-card recordings, serial against parallel writer),
``acquire-paper.json`` (the paper's rates with clock faults: live against re-timed
timestamps), ``annotate.json`` (step latencies per decoder) and, if there,
``annotate-before.json`` (the same benchmark run with ``--code`` on an older checkout,
compared step for step), and replaces the text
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

from _common import ROOT

START, END = "<!-- perf-report:start -->", "<!-- perf-report:end -->"
TARGET_P99_MS = 0.5
ANNOTATE_GOAL_MS = {"640x480": 8.0, "1920x1080": 16.0}


def default_decoder() -> str:
    """The decoder of the Annotate tab as the application opens it (read from the code, not assumed)."""
    import inspect
    import os
    os.environ.setdefault("QT_QPA_PLATFORM", "offscreen")
    from usdemo.gui.annotate.tab import AnnotateTab

    return inspect.signature(AnnotateTab.__init__).parameters["decoder"].default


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


DECODER_WORDS = {
    "h5py-process": "a helper process decoding through h5py, one RGB frame at a time",
    "process": "the helper process reading chunks directly and decompressing a batch in parallel threads, "
               "into Qt's RGB32 layout",
    "chunks": "those threads in the GUI process itself",
    "thread": "a thread of the GUI process, through h5py",
}
ANNOTATE_KEYS = (("held", "arrow held"), ("jump", "random jumps"))


def _code_line(report: dict) -> str:
    """Which usdemo was measured, when the benchmark ran on another checkout's (``--code``)."""
    code = report.get("code", report["machine"])
    if code["commit"] == report["machine"]["commit"] and code.get("dirty") == report["machine"].get("dirty"):
        return ""
    dirty = " with uncommitted changes" if code.get("dirty") else ""
    return f", measuring the usdemo of commit `{code['commit'][:10]}`{dirty} with this benchmark"


def _annotate_table(report: dict) -> list[str]:
    out = ["| size | decoder | held 30/s p50 / p95 | back to back p50 / p95 | label p50 / p95 | random jump p50 / p95 "
           "| GUI-thread CPU held p50 | goal p95 |",
           "|---|---|---|---|---|---|---:|---:|"]
    for r in report["runs"]:
        sc = r["scenarios"]
        cells = " | ".join(f"{sc[k]['p50_ms']:.1f} / {sc[k]['p95_ms']:.1f}" for k in ("held", "back_to_back", "label", "jump"))
        out.append(f"| {r['size']} | {r['decoder']} | {cells} | {sc['held']['cpu_p50_ms']:.1f} ms "
                   f"| {ANNOTATE_GOAL_MS.get(r['size'], 16.0):g} ms |")
    return out


# Steps close in time share the machine's load of that moment, so they are not independent:
# the tests compare medians of blocks of consecutive steps (about a second of each), not steps.
BLOCK_STEPS = {"held": 30, "jump": 10}


def _block_medians(x, k: int) -> np.ndarray:
    x = np.asarray(x, dtype=np.float64)
    n = len(x) // k
    return np.median(x[:n * k].reshape(n, k), axis=1) if n else x


def _differ(a, b, key: str) -> str:
    """How the steps ``a`` compare with ``b``: a two-sided Mann-Whitney U test at 5 % on block medians."""
    k = BLOCK_STEPS[key]
    ba, bb = _block_medians(a, k), _block_medians(b, k)
    u = stats.mannwhitneyu(ba, bb, alternative="two-sided")
    verdict = ("do not differ significantly" if u.pvalue >= 0.05
               else "are shorter" if np.median(ba) < np.median(bb) else "are longer")
    return (f"{verdict} (Mann-Whitney U on medians of blocks of {k} consecutive steps, "
            f"n = {len(ba)} and {len(bb)}, p = {u.pvalue:.2g})")


def annotate_section(report: dict, before: dict | None = None, default_decoder: str = "h5py-process") -> list[str]:
    decoders = list(dict.fromkeys(r["decoder"] for r in report["runs"]))
    words = "; ".join(f"`{d}`{' (the default)' if d == default_decoder else ''}: {DECODER_WORDS.get(d, d)}" for d in decoders)
    out = ["### Annotation steps (`bench/annotate.py --json`)", "",
           f"Key press to frame painted, offscreen Qt, {report['busy']} CPU-bound process(es) running beside; "
           "between events the benchmark sleeps in Qt's event loop, as the application does. Decoders compared "
           f"in the same run, in rounds of A B B A order with the steps pooled ({words}).", "",
           _run_line(report) + f"{_code_line(report)}.", ""]
    out += _annotate_table(report)
    out.append("")
    by = {(r["size"], r["decoder"]): r for r in report["runs"]}
    for size, goal in ANNOTATE_GOAL_MS.items():
        for key, title in ANNOTATE_KEYS:
            parts = []
            for d in decoders:
                r = by.get((size, d))
                if r is not None:
                    p95 = r["scenarios"][key]["p95_ms"]
                    parts.append(f"{p95:.1f} ms with `{d}` ({'within' if p95 <= goal else 'over'} the goal)")
            if parts:
                out.append(f"- {size}, {title}, goal p95 <= {goal:g} ms: " + ", ".join(parts) + ".")
    if before is None:
        return out
    bby = {(r["size"], r["decoder"]): r for r in before["runs"]}
    code = before.get("code", before["machine"])["commit"][:10]
    out += ["", f"The same benchmark on the code before (commit `{code}`, `bench/annotate.py --code`), run just before "
            "on the same machine and recordings:", "", _run_line(before) + f"{_code_line(before)}.", ""]
    out += _annotate_table(before)
    out.append("")
    for (size, d), r in by.items():
        old = bby.get((size, d))
        if old is None:
            continue
        for key, title in ANNOTATE_KEYS:
            a, b = r["scenarios"][key]["wall_ms"], old["scenarios"][key]["wall_ms"]
            line = (f"- {size}, `{d}`, {title}: p95 {old['scenarios'][key]['p95_ms']:.1f} -> "
                    f"{r['scenarios'][key]['p95_ms']:.1f} ms, median {np.median(b):.1f} -> {np.median(a):.1f} ms; "
                    f"the steps after the change {_differ(a, b, key)}")
            if key == "held":
                line += (f"; GUI-thread CPU per held step p50 {old['scenarios']['held']['cpu_p50_ms']:.1f} -> "
                         f"{r['scenarios']['held']['cpu_p50_ms']:.1f} ms")
            out.append(line + ".")
    return out


LIVE_GOALS = {"small": 10.0, "vgg16": 2.0}  # decisions/s on 2 cores with the simulated rig running
LIVE_LATENCY_GOAL_MS = 100.0
LIVE_MEMORY_GOAL_MB = 5.0  # per 1000 decisions


def _vs(value: float, goal: float, load: float, higher: bool = True) -> str:
    """A figure against its goal, never without the load it was measured at."""
    met = value >= goal if higher else value <= goal
    return f"{'meets' if met else 'misses'} {goal:g} at load {load:.1f}"


def live_section(report: dict) -> list[str]:
    out = ["### Live guidance in the window (`bench/live_guidance.py`)", ""]
    out.append("The app's window offscreen with the simulated rig running and the Guide view shown, live guidance "
               "on for the seconds given after its first 20 decisions; a thread posts a synthetic click on a button "
               "of the view every 100 ms (one in flight at a time) and the latency is posting to `clicked`; the "
               "event loop's lateness is how late a 20 ms timer fires. Decision times are those of the decisions "
               "the view drew. The window decides in a guidance process of its own (usdemo/guide/decider.py), "
               "so memory is given for both processes: each one's resident set, from the 20th decision to the end "
               "(per 1000 decisions: that growth scaled by the run's decisions, whatever caused it; "
               "`--tracemalloc` says what the window's process allocated and still holds), and the CPU each used "
               "as a share of one core. "
               "Goals "
               "(2 cores): small preset >= 10 decisions/s, VGG-16 >= 2, click p95 <= 100 ms, memory <= 5 MB per "
               "1000 decisions; each is said met or missed at the load average (1 min) of its run, which on this "
               "shared machine is far above the 1-2 the goals assume.")
    m = report
    out += ["", f"Run of {m['time_utc']}, commit `{m['commit'][:10]}`{' (with uncommitted changes)' if m.get('dirty') else ''}, "
            f"{m['cores']} cores.", ""]
    out.append("| backbone | CPU hog beside | commit, time (UTC) | load (start -> end) | decisions/s | decision p50 / p95 | clicks | "
               "click p50 / p95 / max | timer late p95 | memory | guidance process memory | CPU (GUI thread, guidance "
               "process) | torch threads |")
    out.append("|---|---|---|---|---|---|---:|---|---:|---|---|---|---:|")
    for r in m["runs"]:
        load = max(r["loadavg_start"][0], r["loadavg_end"][0])
        g, e, mem = r["gui_input_latency_ms"], r.get("event_loop_lateness_ms"), r["rss_mb"]
        rate_goal = LIVE_GOALS.get(r["backbone"])
        rate = f"{r['decisions_per_s']:.2f}" + (f" ({_vs(r['decisions_per_s'], rate_goal, load)})" if rate_goal else "")
        clicks = (f"{g['p50']:.0f} / {g['p95']:.0f} / {g['max']:.0f} ms ({_vs(g['p95'], LIVE_LATENCY_GOAL_MS, load, False)})"
                  if g else "none answered")
        memory = (f"{mem['growth']:+.1f} MB over {r['decisions']} ({mem['growth_per_1000_decisions']:+.0f} MB per 1000: "
                  f"{_vs(mem['growth_per_1000_decisions'], LIVE_MEMORY_GOAL_MB, load, False)})")
        late = f"{e['p95']:.0f} ms" if e else "-"
        w = r.get("guidance_process_rss_mb")
        worker = (f"{w['growth']:+.1f} MB ({w['growth_per_1000_decisions']:+.0f} MB per 1000)" if w else
                  "- (decided in the window's process)")
        share = r.get("cpu_share_of_a_core")
        cpu = (f"{share.get('MainThread', 0):.2f}, {share.get('guidance process', 0):.2f} of a core" if share else "-")
        when = (f"`{r['commit'][:7]}`{' (dirty)' if r.get('dirty') else ''}, {r['time_utc'][11:16]}"
                if r.get("commit") else f"`{m['commit'][:7]}` (the file's)")
        out.append(f"| {r['backbone']} | {'yes' if r.get('cpu_bound_process_beside') else 'no'} | {when} "
                   f"| {r['loadavg_start'][0]:.1f} -> {r['loadavg_end'][0]:.1f} | {rate} "
                   f"| {r['decision_ms']['p50']:.0f} / {r['decision_ms']['p95']:.0f} ms | {r.get('clicks_posted', '-')} "
                   f"| {clicks} | {late} | {memory} | {worker} | {cpu} "
                   f"| {r.get('torch_intra_op_threads')} |")
    return out


CRASH_GOAL_MS = 1000.0  # p99 of what a SIGKILL loses, with two CPU-bound processes beside


def training_section(report: dict) -> list[str]:
    """One training of the CPU default (bench/one_training.py)."""
    st, c, m = report["study"], report["config"], report["machine"]
    v = report.get("validation") or {}
    out = ["### One training of the CPU default (`bench/one_training.py`)", "",
           f"`{report['command']}` on bench/results.py's study ({st['recordings']} simulated subjects x {st['seconds']:g} s "
           f"at {st['video_fps']:g} fps, merged votes; {st['validation']} chooses the checkpoint), commit "
           f"{report['commit'][:7]}{' (dirty)' if report.get('dirty') else ''}, {m['cpus']} CPUs, load "
           f"{m['load_before'][0]:g} before and {m['load_after'][0]:g} after:", "",
           f"- {c['backbone']} at {c['image_size'] or 'its default size'}, "
           f"{c['epochs'] if c['warm_start_epochs'] is None else c['warm_start_epochs']} warm-start + "
           f"{c['epochs']} joint epochs, checkpoint chosen by {c['select']}: {report['seconds'] / 60:.1f} minutes "
           f"(target <= {report['target_s'] / 60:.0f}: {'met' if report['met'] else 'missed'}).",
           f"- Chosen: {report.get('best_epoch')}, validation balanced accuracy "
           f"{v.get('val_balanced_accuracy', float('nan')):.3f}"
           + (f", ROC-AUC {v['val_roc_auc']:.3f}" if v.get("val_roc_auc") is not None else "")
           + (f" ({v['val_positive_rate']:.0%} of its frames good)" if v.get("val_positive_rate") is not None else "")
           + (f", move ranking {v['val_ranking']:.3f}"
                                                                   if v.get("val_ranking") is not None else "") + "."]
    sens = report.get("sensitivity") or {}
    if sens.get("ratio") is not None:
        out.append(f"- Pose/force sensitivity of the chosen model: {sens['ratio']:.3f} x the logit's spread on "
                   f"{sens.get('on', 'validation frames')} (guidance refuses a model below 0.05).")
    return out


def crash_section(report: dict) -> list[str]:
    m, inp = report["machine"], report["inputs"]
    loads = m.get("load_avg_per_trial") or [m["load_avg"][0]]
    out = ["### What a crash loses (`bench/crash_loss.py`)", "",
           f"{inp['trials']} recordings through the simulated rig ({inp['video_size']} at {inp['video_fps']:g} fps), each "
           f"SIGKILLed at a random moment with {m.get('cpu_bound_beside', inp.get('load', 0))} CPU-bound process(es) "
           f"beside; loss = kill time - host time of the stream's last sample in the crashed file. Commit "
           f"`{report['git_commit'][:10]}`, {m['cpus']} CPUs, load average (1 min) {min(loads):.1f} to {max(loads):.1f} "
           "over the trials. Goal: p99 <= 1 s.", "",
           "| stream | p50 | p90 | p99 | max | goal |", "|---|---|---|---|---|---|"]
    for name, st in report["summary"].items():
        out.append(f"| {name} | {st['p50_ms']:.0f} ms | {st['p90_ms']:.0f} ms | {st['p99_ms']:.0f} ms | {st['max_ms']:.0f} ms "
                   f"| {_vs(st['p99_ms'], CRASH_GOAL_MS, max(loads), False)} |")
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
        before = args.results / "annotate-before.json"
        lines += annotate_section(json.loads(annotate.read_text()),
                                  json.loads(before.read_text()) if before.exists() else None,
                                  default_decoder()) + [""]
    crash = args.results / "crash-loss.json"
    if crash.exists():
        lines += crash_section(json.loads(crash.read_text())) + [""]
    training = args.results / "one-training.json"
    if training.exists():
        lines += training_section(json.loads(training.read_text())) + [""]
    live = args.results / "live-guidance.json"
    if live.exists():
        lines += live_section(json.loads(live.read_text())) + [""]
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
