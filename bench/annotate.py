"""How long does a step in the Annotate tab take, from the key to the frame on screen?

Makes simulated recordings at 640x480 and 1920x1080 (``usdemo simulate --size``), opens
each in the real Annotate tab (offscreen Qt, window 1600x1000) and presses keys as a
person does, timing each from the moment the key event is sent until the new frame is
painted (the event loop has run and the frame view received its paint). Goal: p95 <= 16 ms
(one refresh at 60 Hz).

Scenarios:
  step @30 Hz    Right held down: auto-repeat at 30 presses/s, forward then back
  step burst     Right pressed back to back with no pause (the prefetch cannot keep up
                 forever: this shows what happens when it runs dry)
  label 1        the 1 key at 5 presses/s: label the frame (fsync'ed journal line) and advance
  random jump    jumps anywhere (Home/End/U, a click on the timeline): mostly not cached,
                 so this is decode time

Each line gives the wall time (what a person waits) and the GUI thread's CPU time, which
other programs sharing the cores cannot inflate. ``--decoder`` names who decodes, or
several separated by commas to compare them in the same run: ``h5py-process`` (the
default: the helper process reading through h5py, one RGB frame at a time), ``process``
(the helper process reading chunks directly and decompressing a batch in parallel
threads, into slots of Qt's RGB32 layout), ``thread`` (a thread of the GUI process,
through h5py), ``chunks`` (the chunk decoding threads in the GUI process itself). ``--busy N`` runs N
CPU-bound processes beside the benchmark (the issue's "one other CPU-bound process").
``--json FILE`` writes p50/p95 per scenario (held, back_to_back, label, jump) and size.
With several decoders, ``--rounds`` (default 2) runs them in A B B A order and pools the
steps, so a load that changes during the run weighs on each decoder alike. ``--code DIR``
measures another checkout's usdemo (a worktree of an older commit) with this same
harness, for a before/after comparison.

    .venv/bin/python bench/annotate.py [--seconds-640 10] [--seconds-1080 5] [--dir DIR]
                                       [--decoder h5py-process,process] [--busy 1] [--json FILE]
                                       [--code OTHER_CHECKOUT]
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

os.environ.setdefault("QT_QPA_PLATFORM", "offscreen")


def _code_root() -> Path:
    """The checkout whose usdemo is measured: this one, or the one ``--code DIR`` names
    (read before anything imports usdemo, which must come from there)."""
    root = Path(__file__).resolve().parents[1]
    for k, arg in enumerate(sys.argv):
        if arg == "--code" and k + 1 < len(sys.argv):
            root = Path(sys.argv[k + 1]).resolve()
        elif arg.startswith("--code="):
            root = Path(arg.split("=", 1)[1]).resolve()
    if not (root / "usdemo" / "__init__.py").is_file():
        sys.exit(f"annotate.py: --code {root} is not a usdemo checkout (no usdemo/__init__.py there); "
                 "give the folder of one, e.g. a git worktree")
    return root


from _common import machine  # noqa: E402

CODE = _code_root()
sys.path.insert(0, str(CODE))  # before the checkout _common put first

from PySide6.QtCore import QEvent, QEventLoop, QObject, Qt, QTimer  # noqa: E402
from PySide6.QtGui import QKeyEvent  # noqa: E402
from PySide6.QtWidgets import QApplication  # noqa: E402

from usdemo.gui.annotate.tab import AnnotateTab  # noqa: E402
from usdemo.recording.frame_cache import DECODERS  # noqa: E402
from usdemo.sim.record import SimulateConfig, simulate_recording  # noqa: E402
from usdemo.study import Study  # noqa: E402

# p95 goals for an arrow held at 30 steps/s and for random jumps, with one CPU-bound process
# beside (the same ones bench/perf_report.py judges against)
GOAL_MS = {"640x480": 8.0, "1920x1080": 16.0}
GOAL_SCENARIOS = ("step @30 Hz", "random jump")
SCENARIO_KEYS = {"step @30 Hz": "held", "step burst": "back_to_back", "label 1 (fsync)": "label", "random jump": "jump"}


class PaintCounter(QObject):
    def __init__(self):
        super().__init__()
        self.paints = 0

    def eventFilter(self, obj, event) -> bool:
        if event.type() == QEvent.Type.Paint:
            self.paints += 1
        return False


def make_recording(folder: Path, size: tuple[int, int], seconds: float) -> Path:
    path = folder / f"sim_{size[0]}x{size[1]}.h5"
    if not path.exists():
        t = time.perf_counter()
        for _ in simulate_recording(path, SimulateConfig(subject=1, seconds=seconds, size=size)):
            pass
        print(f"  made {path.name}: {seconds:g} s in {time.perf_counter() - t:.1f} s", flush=True)
    return path


def press(app, tab, counter, key, modifiers=Qt.KeyboardModifier.NoModifier, repeat=False) -> tuple[float, float]:
    """Send a key press, run the event loop until the cursor's frame is painted.

    Returns (wall ms, GUI-thread CPU ms): the CPU time is what the tab itself costs,
    which other programs loading the machine cannot inflate.
    """
    elapsed = until_painted(app, tab, counter, lambda: app.sendEvent(tab.frame_view, QKeyEvent(QEvent.Type.KeyPress, key, modifiers, "", repeat)))
    if not repeat:
        app.sendEvent(tab.frame_view, QKeyEvent(QEvent.Type.KeyRelease, key, modifiers, "", False))
        app.processEvents()
    return elapsed


def until_painted(app, tab, counter, action) -> tuple[float, float]:
    """Run ``action``, then the event loop until the cursor's frame is painted: (wall ms, cpu ms).

    Between events the loop sleeps, as the application's own event loop does while a
    frame is being decoded (a loop that spun instead would take a core from the decoder).
    """
    before = counter.paints
    c0, t0 = time.thread_time(), time.perf_counter()
    action()
    app.processEvents()
    while not (tab.displayed == tab.session.cursor and counter.paints > before):
        if time.perf_counter() > t0 + 5.0:
            raise RuntimeError(f"frame {tab.session.cursor} was not shown within 5 s")
        app.processEvents(QEventLoop.ProcessEventsFlag.WaitForMoreEvents)  # the wake-up timer bounds the wait
    return (time.perf_counter() - t0) * 1000.0, (time.thread_time() - c0) * 1000.0


def idle(app, seconds: float) -> None:
    """Run the event loop for ``seconds``, asleep between events as the application is."""
    loop, timer = QEventLoop(), QTimer()
    timer.setTimerType(Qt.TimerType.PreciseTimer)
    timer.setSingleShot(True)
    timer.timeout.connect(loop.quit)
    timer.start(max(int(round(seconds * 1000)), 0))
    loop.exec()


def figures(ms) -> str:
    a = np.asarray(ms)
    return f"p50 {np.percentile(a, 50):6.2f}  p95 {np.percentile(a, 95):6.2f}  max {a.max():6.2f}"


def bench_one(app, tab, counter, path: Path, rng) -> dict:
    """(wall ms, cpu ms) per key press, by scenario."""
    tab.open_recording(path)
    n = tab.ref.n_frames
    tab.cache.wait_for_process(timeout=60)
    tab.session.go_to(0)
    idle(app, 1.0)  # the first frames decode and the plots' window is read
    results = {}
    K = Qt.Key
    steps = []
    for key in (K.Key_Right, K.Key_Left):  # held arrow, forward then back: prefetch turns round
        for k in range(n - 1):
            idle(app, 1 / 30)
            steps.append(press(app, tab, counter, key, repeat=k > 0))
    results["step @30 Hz"] = steps
    idle(app, 0.5)
    results["step burst"] = [press(app, tab, counter, K.Key_Right, repeat=k > 0) for k in range(min(n - 1, 120))]
    tab.session.go_to(0)
    idle(app, 0.5)
    labels = []
    for _ in range(min(n - 1, 40)):
        idle(app, 0.2)
        labels.append(press(app, tab, counter, K.Key_1))
    results["label 1 (fsync)"] = labels
    jumps = []
    for frame in rng.integers(0, n, 60):
        idle(app, 0.1)
        if int(frame) != tab.session.cursor:
            jumps.append(until_painted(app, tab, counter, lambda f=int(frame): tab.session.go_to(f)))
    results["random jump"] = jumps
    results["_stats"] = (tab.cache.stats, tab.cache.capacity, tab.cache.ahead, tab.cache.behind)
    return results


def scenario_row(rows) -> dict:
    wall, cpu = np.asarray(rows).T
    return {"p50_ms": float(np.percentile(wall, 50)), "p95_ms": float(np.percentile(wall, 95)),
            "max_ms": float(wall.max()), "cpu_p50_ms": float(np.percentile(cpu, 50)),
            "cpu_p95_ms": float(np.percentile(cpu, 95)), "n": int(len(rows)),
            "wall_ms": [round(float(v), 3) for v in wall]}


def start_busy(n: int) -> list[subprocess.Popen]:
    """N processes that each keep a core busy (pure Python loop) until killed."""
    return [subprocess.Popen([sys.executable, "-c", "while True: pass"]) for _ in range(n)]


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seconds-640", type=float, default=10.0)
    parser.add_argument("--seconds-1080", type=float, default=5.0)
    parser.add_argument("--dir", help="keep the recordings here (default: a temporary folder)")
    parser.add_argument("--decoder", default="h5py-process",
                        help="process, h5py-process, thread or chunks; several separated by commas are run in turn")
    parser.add_argument("--busy", type=int, default=0, help="CPU-bound processes to run beside (default 0)")
    parser.add_argument("--json", type=Path, help="also write the figures to this JSON file")
    parser.add_argument("--code", type=Path, default=CODE,
                        help="measure the usdemo package of this checkout (e.g. a git worktree of an older "
                             "commit) with this benchmark; the JSON names its commit (default: this checkout)")
    parser.add_argument("--rounds", type=int, default=2,
                        help="rounds over every decoder and size, in A B B A order, pooled (default 2)")
    args = parser.parse_args()
    decoders = [d.strip() for d in args.decoder.split(",") if d.strip()]
    for d in decoders:
        if d not in DECODERS:
            parser.error(f"--decoder: {d!r} is not one of {', '.join(DECODERS)}")
    work = Path(args.dir) if args.dir else Path(tempfile.mkdtemp(prefix="usdemo-bench-annotate-"))
    os.environ.setdefault("USDEMO_CONFIG_DIR", str(work / "config"))
    study = Study.open(work / "study")
    print(f"recordings in {study.recordings_dir}", flush=True)
    paths = [
        make_recording(study.recordings_dir, (640, 480), args.seconds_640),
        make_recording(study.recordings_dir, (1920, 1080), args.seconds_1080),
    ]
    app = QApplication.instance() or QApplication([])
    from usdemo.gui.app import collect_in_gui_thread
    collector = collect_in_gui_thread()  # noqa: F841  (the cyclic GC only in the GUI thread, as in the app)
    wake = QTimer()  # an event at least every 100 ms, so no wait for one can hang
    wake.start(100)
    report = {"bench": "annotate", "machine": machine(), "code": machine(CODE), "busy": args.busy, "runs": []}
    print(f"measuring the usdemo of {CODE} (commit {report['code']['commit'][:10]}"
          f"{', with uncommitted changes' if report['code']['dirty'] else ''})")
    busy = start_busy(args.busy)
    print(f"\nkey -> frame painted, offscreen Qt, window 1600x1000, goal p95 (held, jumps) <= "
          f"{', '.join(f'{v:g} ms at {k}' for k, v in GOAL_MS.items())}; "
          f"{args.busy} CPU-bound process(es) beside")
    print(f"load average before: {' '.join(f'{x:.2f}' for x in os.getloadavg())} on {os.cpu_count()} cores")
    try:
        # Rounds in A B B A order, each decoder on each size in every round, pooled per
        # decoder: a load that rises or falls during the run hits every decoder alike.
        pooled: dict[tuple[str, str], dict] = {}
        for r in range(args.rounds):
            order = decoders if r % 2 == 0 else decoders[::-1]
            for decoder in order:
                for path in paths:
                    shutil.rmtree(study.labels_dir, ignore_errors=True)
                    tab = AnnotateTab(study, annotator="bench", decoder=decoder)
                    tab.resize(1600, 1000)
                    tab.show()
                    counter = PaintCounter()
                    tab.frame_view.viewport().installEventFilter(counter)
                    try:
                        results = bench_one(app, tab, counter, path, np.random.default_rng(r))
                    finally:
                        tab.shutdown()
                        tab.deleteLater()
                    stats, capacity, ahead, behind = results.pop("_stats")
                    size = path.stem.split("_")[-1]
                    key = (decoder, size)
                    entry = pooled.setdefault(key, {"rows": {}, "hits": 0, "misses": 0, "decoded": 0,
                                                    "capacity": capacity, "ahead": ahead, "behind": behind})
                    for name, rows in results.items():
                        entry["rows"].setdefault(name, []).extend(rows)
                    entry["hits"] += stats.hits
                    entry["misses"] += stats.misses
                    entry["decoded"] += stats.decoded
                    print(f"  round {r + 1}/{args.rounds}: {path.name}, decoder {decoder} done "
                          f"(load average {os.getloadavg()[0]:.2f})", flush=True)
        for (decoder, size), entry in pooled.items():
            print(f"\n{size}, decoder {decoder}  (cache {entry['capacity']} frames, {entry['ahead']} ahead / "
                  f"{entry['behind']} behind; {args.rounds} round(s) pooled)")
            print(f"  {'':16s} {'wall ms (key -> painted)':34s}   {'GUI-thread CPU ms':30s}")
            run = {"decoder": decoder, "size": size, "rounds": args.rounds, "scenarios": {},
                   "cache": {k: entry[k] for k in ("hits", "misses", "decoded")}}
            for name, rows in entry["rows"].items():
                wall, cpu = np.asarray(rows).T
                limit = GOAL_MS.get(size) if name in GOAL_SCENARIOS else None
                goal = "" if limit is None else ("  ok" if np.percentile(wall, 95) <= limit else "  over goal")
                print(f"  {name:16s} {figures(wall)}   {figures(cpu)}  n={len(rows)}{goal}")
                run["scenarios"][SCENARIO_KEYS[name]] = scenario_row(rows)
            print(f"  cache: {entry['hits']} hits, {entry['misses']} misses, {entry['decoded']} decoded")
            report["runs"].append(run)
        report["loadavg_after"] = list(os.getloadavg())
        print(f"\nload average after: {' '.join(f'{x:.2f}' for x in os.getloadavg())} (other programs on these cores inflate the wall times, not the CPU times)")
    finally:
        for p in busy:
            p.kill()
            p.wait()
        if not args.dir:
            shutil.rmtree(work, ignore_errors=True)
    if args.json is not None:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        args.json.write_text(json.dumps(report, indent=1) + "\n")
        print(f"figures written to {args.json}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
