"""Live guidance in the window: decisions/s, decision time, GUI input latency and memory, with the simulated rig running.

    .venv/bin/python bench/live_guidance.py --seconds 60 --json bench/results/live-guidance.json
        [--backbones small vgg16] [--beside] [--n 1000] [--rate 10]

For each backbone it starts the app's window (offscreen) on a scratch study with the
default simulated rig running, shows the Model tab's Guide view and turns on "Live on
the rig" for ``--seconds``, while a thread posts a synthetic mouse click (press and
release, asked of the GUI thread and timestamped when asked, so it waits in the event queue
as a real input event does) on a button of the Guide view every 100 ms: the GUI input
latency is the time from asking to the button's ``clicked``. It reports
decisions/s, the decision time (p50/p95, ``Decision.seconds``), the click latency
(p50/p95/max), the view's draws and skipped draws, and the resident memory of the
window's process and of the guidance process (the window decides in a process of its own,
usdemo/guide/decider.py) at the 20th decision and at the end (growth, and growth per 1000
decisions); the round trip is from a frame's request leaving the window's process to its
answer arriving, and each thread's share of a core over the measured seconds (the GUI
thread, the rig's device threads, the relay, the guidance process). ``--beside`` runs one
CPU-bound process beside it for the whole run (the case of a busy machine).

Each backbone runs in a fresh process (so memory is its own). The small preset's run is
trained for two steps on a scratch phantom study; VGG-16's weights are the same run's
rebuilt at VGG-16's size (untrained: the time of a decision does not depend on the
weights). The load average (1, 5, 15 min) is recorded at the start and the end of every
run: no figure means anything on a shared machine without it.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

import numpy as np

from _common import ROOT, git_commit  # noqa: E402  (this checkout's usdemo first on sys.path)

WARM_DECISIONS = 20  # memory is measured from here: the first decisions allocate what every later one reuses
CLICK_PERIOD_S = 0.1
TICK_MS = 20


def rss_mb(pid: int | str = "self") -> float:
    """A process's resident set (this one's by default), MB; NaN when it is gone."""
    try:
        with open(f"/proc/{pid}/status") as f:
            for line in f:
                if line.startswith("VmRSS:"):
                    return int(line.split()[1]) / 1024.0
    except OSError:
        pass
    return float("nan")


def make_study(root: Path, backbone: str):
    """A scratch study: two phantom recordings and one run of ``backbone`` (see the module docstring)."""
    import torch

    from usdemo.jobs import run_to_end
    from usdemo.model import TrainConfig
    from usdemo.model.checkpoint import load_checkpoint, save_checkpoint
    from usdemo.model.data import Normalization
    from usdemo.model.network import build_model
    from usdemo.model.runs import train_job
    from usdemo.sim.record import SimulateConfig, simulate_recording
    from usdemo.study import Study

    study = Study.open(root)
    paths = []
    for k in (1, 2):
        path = study.recordings_dir / f"SIM-{k:02d}_scan.h5"
        run_to_end(simulate_recording(path, SimulateConfig(subject=k, seconds=8.0, seed=k, size=(64, 64), video_fps=3.0,
                                                           imu_hz=50.0, ft_hz=100.0)))
        paths.append(str(path))
    out = study.runs_dir / backbone
    cfg = TrainConfig(data=paths, out=str(out), backbone="small", image_size=64, epochs=1, warm_start_epochs=0,
                      batch_size=8, tensorboard=False, num_workers=0, val_subject="SIM-02", max_steps=2)
    run_to_end(train_job(cfg))
    if backbone != "small":
        best = out / "best.pt"
        ckpt = load_checkpoint(best)
        arch = dict(ckpt["architecture"], backbone=backbone, image_size=None)
        model = build_model(arch["variant"], backbone, float(arch.get("dropout", 0.5)),
                            Normalization.from_dict(ckpt["normalization"]), None)
        ckpt.update(architecture=arch, model={k: v.detach().clone() for k, v in model.state_dict().items()})
        for key in ("format", "format_version", "software_version"):
            ckpt.pop(key, None)
        save_checkpoint(best, ckpt)
        del model
        torch.set_num_threads(torch.get_num_threads())
    return study


def thread_cpu_s() -> dict[str, float]:
    """CPU seconds (user + system) each thread of this process has used, by Python thread name (the GUI thread
    is the main one; threads Python does not know, torch's and Qt's, are summed as "native")."""
    tick = os.sysconf("SC_CLK_TCK")
    names = {t.native_id: t.name for t in threading.enumerate()}
    used: dict[str, float] = {}
    for task in Path("/proc/self/task").iterdir():
        try:
            fields = (task / "stat").read_text().rsplit(")", 1)[1].split()
        except OSError:  # ended meanwhile
            continue
        name = names.get(int(task.name), "native")
        used[name] = used.get(name, 0.0) + (int(fields[11]) + int(fields[12])) / tick
    return used


def process_cpu_s(pid: int) -> float:
    """CPU seconds a process has used (user + system); NaN when it is gone."""
    try:
        fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    except OSError:
        return float("nan")
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


class Clicker:
    """Every CLICK_PERIOD_S its own thread asks the GUI thread for a click on ``button`` (a press and a release sent
    there); the latency is from that request, which waits in the GUI thread's event queue as a real input event
    would, to the button's ``clicked``. The events are made and sent in the GUI thread: a QMouseEvent made in
    another thread and posted from it corrupted the heap (glibc's "unaligned tcache chunk" abort) with a CPU hog
    beside."""

    def __init__(self, button):
        from usdemo.gui.relay import relay

        self.button = button
        self.posted: list[float] = []
        self.clicked: list[float] = []
        self.halt = threading.Event()
        button.clicked.connect(lambda: self.clicked.append(time.monotonic()))
        relay()  # made here, in the GUI thread
        self.thread = threading.Thread(target=self._run, name="bench clicker", daemon=True)

    def _click(self) -> None:  # in the GUI thread
        from PySide6.QtCore import QCoreApplication, QEvent, QPointF, Qt
        from PySide6.QtGui import QMouseEvent

        centre = QPointF(self.button.width() / 2, self.button.height() / 2)
        for kind in (QEvent.MouseButtonPress, QEvent.MouseButtonRelease):
            buttons = Qt.LeftButton if kind == QEvent.MouseButtonPress else Qt.NoButton
            QCoreApplication.sendEvent(self.button, QMouseEvent(kind, centre, centre, Qt.LeftButton, buttons,
                                                                Qt.NoModifier))

    def _run(self) -> None:
        from usdemo.gui.relay import call_in_gui

        while not self.halt.wait(CLICK_PERIOD_S):
            # One click in flight at a time, as a person clicking and waiting would do.
            if len(self.clicked) < len(self.posted):
                continue
            self.posted.append(time.monotonic())
            call_in_gui(self.button, self._click)

    def latencies_ms(self) -> np.ndarray:
        n = min(len(self.posted), len(self.clicked))
        return 1e3 * (np.asarray(self.clicked[:n]) - np.asarray(self.posted[:n]))


def say(text: str) -> None:
    print(f"[{time.strftime('%H:%M:%S')}] {text}", file=sys.stderr, flush=True)


def one(backbone: str, seconds: float, n: int, rate: float, video: str | None = None, trace: bool = False) -> dict:
    os.environ.setdefault("QT_QPA_PLATFORM", "offscreen")
    from PySide6.QtCore import QEventLoop, QTimer
    from PySide6.QtWidgets import QApplication

    from usdemo.gui.main_window import MainWindow

    load_start = os.getloadavg()
    scratch = tempfile.TemporaryDirectory(prefix="usdemo-live-bench-")
    app = QApplication.instance() or QApplication([])
    from usdemo.gui.app import collect_in_gui_thread
    collector = collect_in_gui_thread()  # noqa: F841  (the cyclic GC only in the GUI thread, as in the app)
    say(f"{backbone}: making the study")
    study = make_study(Path(scratch.name) / "study", backbone)
    say("starting the window")
    rig = None
    if video:  # a lighter simulated rig than the app's default
        from usdemo.acquire.rig import simulated_config

        size, fps = video.split("@")
        w, h = (int(v) for v in size.split("x"))
        rig = simulated_config(video_size=(w, h), video_fps=float(fps))
    window = MainWindow(study, rig)
    window.show()
    view = window.model.guide
    seen: list[float] = []
    marks: dict = {}
    clicks = lambda: clicker.clicked if clicker is not None else []  # noqa: E731
    clicker = None

    def spin(condition, timeout_s: float) -> bool:
        """Run the window's own event loop until ``condition`` holds (checked every 50 ms) or ``timeout_s``."""
        loop = QEventLoop()
        end = time.monotonic() + timeout_s
        said = [time.monotonic()]

        def check():
            if condition() or time.monotonic() > end:
                loop.quit()
            elif time.monotonic() - said[0] > 10:
                said[0] = time.monotonic()
                say(f"rig {window.acquire.session.state}, live {view.controls.live.isChecked()}, "
                    f"{view.live_count} decisions, {len(clicks())} clicks of {len(clicker.posted) if clicker else 0} "
                    f"(clicker alive {clicker is not None and clicker.thread.is_alive()}); {view.notice.text()}")

        timer = QTimer()
        timer.timeout.connect(check)
        timer.start(50)
        if not condition():
            loop.exec()
        timer.stop()
        return condition()

    if not spin(lambda: window.acquire.session.state == "running", 60):
        raise SystemExit(f"the simulated rig did not start: {window.acquire.session.error}")
    say("rig running; opening the Guide view")
    window.show_tab("guide")
    spin(lambda: view.worker is None and len(view.decisions) >= 1, 300)  # the view opens the run on a recording first
    view.controls.n.setValue(n)
    view.controls.rate.setValue(rate)

    steps = [0]
    trips: list[float] = []

    def on_record(record):  # the records the view takes (the newest of those made since it last took one)
        if record.kind == "step" and record.result is not None:
            steps[0] = record.step
            if "t" not in marks and record.step >= WARM_DECISIONS:
                marks.update(t=time.monotonic(), rss=rss_mb(), renders=view.renders, skipped=view.skipped,
                             step=record.step, pid=view.decider.pid, rss_worker=rss_mb(view.decider.pid),
                             cpu=thread_cpu_s(), cpu_worker=process_cpu_s(view.decider.pid))
                if trace:
                    import tracemalloc

                    tracemalloc.start(8)
            elif "t" in marks:
                seen.append(record.result.seconds)
                trips.append(record.result.round_trip_s)

    say("live on")
    view.controls.live.setChecked(True)
    if not spin(lambda: view.worker is not None and view.controls.live.isChecked() and view.rig_session.state == "running",
                120):
        raise SystemExit(f"live guidance did not start: {view.notice.text()}")
    drawn = view._live_step  # every decision the view takes from the live loop passes here

    def hooked(record):
        on_record(record)
        drawn(record)

    view._live_step = hooked
    if not spin(lambda: "t" in marks, 300):
        raise SystemExit(f"fewer than {WARM_DECISIONS} decisions in 300 s: {view.notice.text()}")
    say(f"measuring for {seconds:g} s")
    clicker = Clicker(view.controls.forward)
    clicker.thread.start()
    ticks: list[float] = []
    ticker = QTimer()  # the event loop's own lateness: what any click or key would wait behind
    ticker.timeout.connect(lambda: ticks.append(time.monotonic()))
    ticker.start(TICK_MS)
    stop_at = marks["t"] + seconds
    spin(lambda: time.monotonic() >= stop_at, seconds + 30)
    clicker.halt.set()
    ticker.stop()
    gaps = np.diff(np.asarray(ticks)) * 1e3 - TICK_MS if len(ticks) > 1 else np.zeros(0)
    clicker.thread.join(1.0)
    t_end, rss_end, count = time.monotonic(), rss_mb(), steps[0]
    rss_worker_end = rss_mb(marks["pid"])
    if trace:
        import tracemalloc

        held = tracemalloc.take_snapshot().statistics("traceback")
        tracemalloc.stop()
        say(f"allocated since the {WARM_DECISIONS}th decision and still held, largest first:")
        for stat in held[:12]:
            say(f"  {stat.size / 1e6:7.2f} MB in {stat.count} blocks: " +
                " <- ".join(f"{Path(f.filename).name}:{f.lineno}" for f in list(stat.traceback)[::-1][:4]))
    cpu_end, cpu_worker_end = thread_cpu_s(), process_cpu_s(marks["pid"])
    wall = t_end - marks["t"]
    # Each thread's share of a core over the measured seconds: a GUI thread near 1.0 is busy itself; one far
    # below it while the event loop is late waits (for the GIL, or for a core).
    cpu_share = {name: round((cpu_end[name] - marks["cpu"].get(name, 0.0)) / wall, 3) for name in sorted(cpu_end)}
    cpu_share["guidance process"] = round((cpu_worker_end - marks["cpu_worker"]) / wall, 3)
    renders, skipped = view.renders - marks["renders"], view.skipped - marks["skipped"]
    view.controls.live.setChecked(False)
    spin(lambda: view.worker is None, 60)
    lat = clicker.latencies_ms()
    decided = np.asarray(seen) * 1e3  # of the decisions the view was handed
    made = count - marks["step"]
    threads = getattr(view, "threads", None)
    window.close()
    app.processEvents()
    scratch.cleanup()
    return {
        "backbone": backbone, "n": n, "max_rate_hz": rate, "seconds": round(t_end - marks["t"], 2), "decisions": made,
        "decisions_per_s": round(made / (t_end - marks["t"]), 3),
        "decision_ms": {"p50": round(float(np.percentile(decided, 50)), 2), "p95": round(float(np.percentile(decided, 95)), 2)}
        if len(decided) else None,
        "round_trip_ms": {"p50": round(float(np.percentile(trips, 50)) * 1e3, 2),
                          "p95": round(float(np.percentile(trips, 95)) * 1e3, 2)} if trips else None,
        "decisions_in": "a guidance process of their own",
        "gui_input_latency_ms": {"clicks": int(len(lat)), "p50": round(float(np.percentile(lat, 50)), 2),
                                 "p95": round(float(np.percentile(lat, 95)), 2), "max": round(float(lat.max()), 2)}
        if len(lat) else None,
        "clicks_posted": len(clicker.posted), "clicks_unanswered": len(clicker.posted) - len(lat),
        "event_loop_lateness_ms": {"ticks": int(len(ticks)), "expected_ticks": int(1e3 * (t_end - marks["t"]) / TICK_MS),
                                   "p50": round(float(np.percentile(gaps, 50)), 2), "p95": round(float(np.percentile(gaps, 95)), 2),
                                   "max": round(float(gaps.max()), 2)} if len(gaps) else None,
        "draws": renders, "skipped_draws": skipped,
        "rss_mb": {"at_warm": round(marks["rss"], 1), "end": round(rss_end, 1), "growth": round(rss_end - marks["rss"], 1),
                   "growth_per_1000_decisions": round(1000 * (rss_end - marks["rss"]) / max(1, made), 1)},
        "guidance_process_rss_mb": {"at_warm": round(marks["rss_worker"], 1), "end": round(rss_worker_end, 1),
                                    "growth": round(rss_worker_end - marks["rss_worker"], 1),
                                    "growth_per_1000_decisions":
                                        round(1000 * (rss_worker_end - marks["rss_worker"]) / max(1, made), 1)},
        "torch_intra_op_threads": threads,
        "cpu_share_of_a_core": cpu_share,
        "loadavg_start": [round(v, 2) for v in load_start], "loadavg_end": [round(v, 2) for v in os.getloadavg()],
    }


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seconds", type=float, default=60.0, help="measured seconds per backbone, after the first decisions")
    ap.add_argument("--json", metavar="OUT.json", help="write the figures here")
    ap.add_argument("--backbones", nargs="+", default=["small", "vgg16"])
    ap.add_argument("--n", type=int, default=1000, help="candidates per decision (default 1000, the paper's)")
    ap.add_argument("--rate", type=float, default=10.0, help="the view's cap on decisions a second (default 10)")
    ap.add_argument("--beside", action="store_true", help="run one CPU-bound process beside each run")
    ap.add_argument("--video", metavar="WxH@FPS", help="the simulated rig's video (default: the app's simulated rig)")
    ap.add_argument("--tracemalloc", action="store_true",
                    help="say (on stderr) what the window's process allocated while measuring and still holds "
                         "(slows it: the figures of such a run are not comparable)")
    ap.add_argument("--one", metavar="BACKBONE", help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args.one:
        print(json.dumps(one(args.one, args.seconds, args.n, args.rate, args.video, args.tracemalloc)))
        return 0
    runs = []
    found = git_commit(("usdemo", "bench/*.py"))  # the code that runs (not the results file a first run wrote)
    for backbone in args.backbones:
        hog = subprocess.Popen([sys.executable, "-c", "while True: pass"]) if args.beside else None
        try:
            done = subprocess.run([sys.executable, __file__, "--one", backbone, "--seconds", str(args.seconds),
                                   "--n", str(args.n), "--rate", str(args.rate)] + (["--video", args.video] if args.video else [])
                                  + (["--tracemalloc"] if args.tracemalloc else []),
                                  stdout=subprocess.PIPE, text=True)
        finally:
            if hog is not None:
                hog.kill()
                hog.wait()
        if done.returncode != 0:
            return done.returncode
        run = json.loads(done.stdout.strip().splitlines()[-1])
        run["cpu_bound_process_beside"] = bool(args.beside)
        run["video"] = args.video or "the app's simulated rig"
        run["commit"], run["dirty"] = found["commit"], found["dirty"]  # a file keeps runs of several commits
        run["time_utc"] = time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime())
        runs.append(run)
        d, g, m, e = run["decision_ms"], run["gui_input_latency_ms"], run["rss_mb"], run["event_loop_lateness_ms"]
        w = run["guidance_process_rss_mb"]
        clicks = f"click p50 {g['p50']:.0f} / p95 {g['p95']:.0f} ms ({g['clicks']} clicks)" if g else (
            f"{run['clicks_posted']} clicks posted, none answered")
        late = f"event loop late p50 {e['p50']:.0f} / p95 {e['p95']:.0f} / max {e['max']:.0f} ms" if e else "no timer tick"
        print(f"{backbone:>6}{' +1 CPU hog' if args.beside else ''}: {run['decisions_per_s']:.1f} decisions/s, "
              f"decision p50 {d['p50']:.0f} / p95 {d['p95']:.0f} ms, {clicks}, {late}, "
              f"memory {m['growth']:+.1f} MB (guidance process {w['growth']:+.1f} MB) over {run['decisions']} decisions, "
              f"load {run['loadavg_start'][0]:.2f} -> {run['loadavg_end'][0]:.2f}", flush=True)
        busy = sorted(run["cpu_share_of_a_core"].items(), key=lambda kv: -kv[1])
        print("        share of a core: " + ", ".join(f"{name} {share:.2f}" for name, share in busy if share >= 0.01),
              flush=True)
    report = {"benchmark": "live_guidance", "commit": found["commit"], "dirty": found["dirty"], "cores": os.cpu_count(),
              "affinity": len(os.sched_getaffinity(0)), "python": platform.python_version(),
              "time_utc": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()), "runs": runs}
    if args.json:
        path = Path(args.json)
        old = json.loads(path.read_text()) if path.is_file() else None
        if old and old.get("benchmark") == "live_guidance":  # quiet and beside runs go in one file
            keep = [r for r in old["runs"] if (r["backbone"], r.get("cpu_bound_process_beside")) not in
                    {(r2["backbone"], r2["cpu_bound_process_beside"]) for r2 in runs}]
            report["runs"] = keep + runs
        path.write_text(json.dumps(report, indent=1))
        print(f"wrote {path}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
