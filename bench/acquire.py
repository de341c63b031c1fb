"""Acquisition benchmark on the simulated rig (prints figures; not a test).

1. The paper's rates (video 640x480 @ 60 fps, IMU 200 Hz, F/T 1000 Hz) for --seconds
   (default 60): samples recorded / produced per stream, drops, writer CPU share, MB/s
   written against the raw disk write speed measured in the same run.
2. Timestamp error against /sim/<stream>/true_t_ns, p50 / p99, corrected vs naive
   (receive time), with 100 ppm drift, 1 s offset and 0.1-8 ms random transport delay
   injected into the IMU and F/T twins.
3. Highest sustained rates: video 1920x1080 at 30 and 60 fps; F/T at 1000-7000 Hz.

With ``--replay WxH@FPS`` (repeatable) only the replay-card probe runs, for --seconds,
once per writer design (``--writer serial|parallel|both``: lz4 inside h5py's write, one
frame at a time, against frames compressed in worker threads and written as direct
chunks), optionally with the IMU 200 Hz and F/T 1000 Hz twins alongside (``--sensors``)
and the Acquire tab's video preview drawing at 25 Hz (``--preview``, offscreen Qt).

``--json FILE`` writes every figure printed (per stream: recorded_fraction,
queue_drops, mb_per_s on disk), the raw disk speed, the git commit and the load average.

Usage: python bench/acquire.py [--seconds 60] [--short 15] [--out DIR] [--json FILE]
       python bench/acquire.py --replay 1920x1080@60 --seconds 60 --sensors --preview --json FILE
"""

from __future__ import annotations

import argparse
import json
import os
import tempfile
import threading
import time
from pathlib import Path

import numpy as np

from _common import machine
from usdemo.acquire.device import Device, DeviceInfo, Sample
from usdemo.acquire.recorder import Recorder
from usdemo.jobs import run_to_end
from usdemo.rig import build_rig, simulated_config
from usdemo.recording import Recording

CLOCK_FAULTS = {"clock_offset_s": 1.0, "drift_ppm": 100.0, "delay_min_ms": 0.1, "delay_max_ms": 8.0}


def disk_write_mb_s(folder: Path, mb: int = 512) -> float:
    """Raw sequential write speed with fsync, like ``dd conv=fsync``."""
    path = folder / "ddtest.bin"
    block = os.urandom(8 << 20)
    t0 = time.perf_counter()
    with open(path, "wb") as fh:
        for _ in range(mb // 8):
            fh.write(block)
        fh.flush()
        os.fsync(fh.fileno())
    dt = time.perf_counter() - t0
    path.unlink()
    return mb / dt


def _thread_cpu_s(native_id: int) -> float:
    """CPU seconds (user + system) of one thread of this process, from /proc."""
    with open(f"/proc/self/task/{native_id}/stat") as fh:
        fields = fh.read().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


def _pool_cpu_s() -> float:
    """CPU seconds of the writer's compression threads alive now."""
    total = 0.0
    for t in threading.enumerate():
        if t.name.startswith("usdemo-compress") and t.native_id:
            try:
                total += _thread_cpu_s(t.native_id)
            except OSError:
                pass
    return total


def record(path: Path, seconds: float, **cfg_kwargs):
    simulation = cfg_kwargs.pop("simulation", {})
    cfg = simulated_config(**cfg_kwargs, **simulation)
    with build_rig(cfg) as rig:
        rec = Recorder(path, rig.devices, subject="SIM-01", truth=rig.truth)
        cpu = {}
        wall0 = time.monotonic()
        proc0 = time.process_time()
        statuses = []
        for event in rec.run(duration_s=seconds, status_interval_s=1.0):
            statuses.append(event.detail)
            t = rec._writer_thread
            if t is not None and t.native_id and t.is_alive():
                try:
                    cpu["writer"] = _thread_cpu_s(t.native_id)
                except OSError:
                    pass
        wall = time.monotonic() - wall0
        proc = time.process_time() - proc0
    return statuses[-1], cpu.get("writer", float("nan")), wall, proc


class ReplayCard(Device):
    """Pre-rendered phantom frames paced at ``fps``: the recorder's own limit at a frame
    size, without the simulated card's rendering cost (which a real card does not have)."""

    stream = "video"

    def __init__(self, size=(1920, 1080), fps=60.0, n=30):
        super().__init__()
        from usdemo.sim import Phantom, demonstrate, make_subject

        subject = make_subject(1)
        demo = demonstrate(subject, 10.0, seed=1)
        st = demo.state_at(np.linspace(2.0, 8.0, n))
        ph = Phantom(subject)
        self.frames = [ph.render(st.quat_wxyz[i], st.wrench[i], st.offset_mm[i], size=(size[1], size[0]),
                                 frame_index=i) for i in range(n)]
        self.fps, self.size, self.k, self.t0 = fps, size, 0, 0

    def open(self):
        self.stats.connected = True
        return DeviceInfo("video", "bench:replay", self.fps, "RGB uint8", (self.size[1], self.size[0], 3))

    def start(self):
        self.t0 = time.monotonic_ns()

    def read(self, timeout=0.1):
        due = self.t0 + int(self.k * 1e9 / self.fps)
        wait = (due - time.monotonic_ns()) * 1e-9
        if wait > timeout:
            time.sleep(timeout)
            return []
        if wait > 0:
            time.sleep(wait)
        out = []
        now = time.monotonic_ns()
        while self.t0 + int(self.k * 1e9 / self.fps) <= now:  # late: deliver every frame owed, none skipped
            out.append(Sample(self.frames[self.k % len(self.frames)], now, seq=self.k))
            self.k += 1
        self.stats.add(received=len(out))
        return out

    def stop(self):
        pass

    def close(self):
        self.stats.connected = False


def record_replay(path: Path, seconds: float, size, fps, *, writer: str = "parallel", sensors: bool = False,
                  preview: bool = False) -> dict:
    """One replay-card recording; returns the final status and the CPU the writer used."""
    card = ReplayCard(size, fps)
    threads = 0 if writer == "serial" else None
    rig = None
    devices, truth = {"video": card}, {}
    if sensors:
        cfg = simulated_config(imu_hz=200.0, ft_hz=1000.0)
        del cfg.devices["video"]
        rig = build_rig(cfg)
        devices.update(rig.devices)
        truth = dict(rig.truth)
        truth["video"] = lambda sample: sample.recv_ns  # the replay card stamps each frame as it hands it over
    try:
        rec = Recorder(path, devices, subject="SIM-01", preroll_s=0.5 if not sensors else 2.0, truth=truth or None,
                       compress_threads=threads)
        cpu = {"writer": 0.0, "pool": 0.0}
        out = {}

        done = threading.Event()

        def watch() -> None:  # the writer's CPU until its threads end (it drains its queue after the stop)
            while not done.wait(0.1):
                t = rec._writer_thread
                if t is not None and t.native_id and t.is_alive():
                    try:
                        cpu["writer"] = _thread_cpu_s(t.native_id)
                    except OSError:
                        pass
                cpu["pool"] = max(cpu["pool"], _pool_cpu_s())

        def run() -> None:
            watcher = threading.Thread(target=watch, name="bench-watch", daemon=True)
            watcher.start()
            wall0 = time.monotonic()
            out["final"] = run_to_end(rec.run(duration_s=seconds, status_interval_s=1.0))
            out["wall"] = time.monotonic() - wall0
            done.set()
            watcher.join()

        proc0 = time.process_time()
        if preview:
            out["preview_frames"] = _run_with_preview(rec, run)
        else:
            run()
        out["process_cpu"] = time.process_time() - proc0
        out["writer_cpu"] = cpu["writer"] + cpu["pool"]
        return out
    finally:
        if rig is not None:
            rig.close()


def _run_with_preview(rec: Recorder, run) -> int:
    """Run the recording in a thread while an offscreen VideoView shows the newest frame
    from the GUI thread, paced as the Acquire tab paces it (25 Hz, down to 10 Hz when the
    GUI thread is too busy or the video loses frames). Returns the frames drawn."""
    os.environ.setdefault("QT_QPA_PLATFORM", "offscreen")
    from PySide6.QtCore import QTimer
    from PySide6.QtWidgets import QApplication

    try:
        from usdemo.acquire.pacing import PreviewPacer
        from usdemo.gui.acquire.video_view import VideoView
    except ImportError:
        from usdemo.acquire.pacing import PreviewPacer
        from usdemo.gui.acquire.video_view import VideoView

    app = QApplication.instance() or QApplication([])
    from usdemo.gui.app import collect_in_gui_thread
    collector = collect_in_gui_thread()  # noqa: F841  (the cyclic GC only in the GUI thread, as in the app)
    view = VideoView()
    view.resize(960, 540)
    view.show()
    worker = threading.Thread(target=run, name="bench-recording")
    pacer = PreviewPacer()
    paced = [0.0]

    def tick() -> None:
        latest = rec.acquisition.latest("video")
        if latest is not None:
            view.show_frame(*latest)
        now = time.monotonic()
        if rec.state == "recording" and now - paced[0] > 0.16:  # as the tab's status refresh
            paced[0] = now
            streams = rec.status().streams.values()
            lost = sum(st.queue_drops for st in streams) + sum(st.dropped for st in streams if st.name == "video")
            period = pacer.update(now, time.thread_time(), lost, max(1.0, 0.02 * rec.acquisition.infos["video"].nominal_rate_hz))
            if period != timer.interval():
                timer.setInterval(period)
        if not worker.is_alive():
            app.quit()

    timer = QTimer()
    timer.setInterval(pacer.period_ms)
    timer.timeout.connect(tick)
    worker.start()
    timer.start()
    app.exec()
    worker.join()
    timer.stop()
    shown = view.frames_shown
    view.close()
    view.deleteLater()
    app.processEvents()
    return shown


def stream_bytes(path: Path) -> dict[str, int]:
    """Bytes each stream's datasets take on disk (after compression)."""
    import h5py

    out = {}
    with h5py.File(path, "r") as f:
        for name in f.attrs["streams"]:
            name = name.decode() if isinstance(name, bytes) else str(name)
            total = 0
            for key in f[name]:
                obj = f[name][key]
                if isinstance(obj, h5py.Dataset):
                    total += obj.id.get_storage_size()
            out[name] = total
    return out


def replay_row(path: Path, result: dict, *, size, fps, seconds, writer, sensors, preview, disk) -> dict:
    """Everything measured in one replay-card recording, as plain numbers."""
    comp = completeness(path)
    on_disk = stream_bytes(path)
    final = result["final"]
    streams = {}
    for name, row in comp.items():
        if name.startswith("_"):
            continue
        st = final.streams[name]
        # what the recorder lost never reached the file: produced is at least recorded + lost here
        # (a sequence range alone undercounts when the device restarts its numbering)
        produced = max(row["produced"], row["recorded"] + st.queue_drops)
        entry = {"recorded": row["recorded"], "produced": produced,
                 "recorded_fraction": row["recorded"] / produced if produced else float("nan"),
                 "queue_drops": st.queue_drops, "dropped_upstream": st.dropped,
                 "mb_per_s": on_disk[name] / 1e6 / comp["_duration"]}
        for key in ("err_p50", "err_p99"):
            if key in row:
                entry[key + "_ms"] = float(row[key])
        streams[name] = entry
    file_mb_s = comp["_bytes"] / 1e6 / comp["_duration"]
    return {"probe": f"replay {size[0]}x{size[1]}@{fps:g}", "width": size[0], "height": size[1], "fps": fps,
            "seconds": seconds, "writer": writer, "sensors": sensors, "preview": preview,
            "preview_frames": result.get("preview_frames"), "streams": streams, "file_mb_per_s": file_mb_s,
            "disk_fraction": file_mb_s / disk, "writer_cpu_share": result["writer_cpu"] / result["wall"],
            "process_cpu_share": result["process_cpu"] / result["wall"], "loadavg_after": list(os.getloadavg())}


def print_replay(row: dict) -> None:
    v = row["streams"]["video"]
    line = (f"  {row['probe']:<24} {row['writer']:<8} {v['recorded']:>6}/{v['produced']:<6} "
            f"{v['recorded_fraction'] * 100:7.2f}% {v['queue_drops']:>6} {row['file_mb_per_s']:7.1f} "
            f"{row['disk_fraction'] * 100:6.1f}% {row['writer_cpu_share'] * 100:6.0f}%")
    for name in ("imu", "ft"):
        if name in row["streams"]:
            s = row["streams"][name]
            line += f"  {name} {s['recorded_fraction'] * 100:.2f}% qd {s['queue_drops']}"
    print(line, flush=True)


def parse_replay(text: str) -> tuple[tuple[int, int], float]:
    try:
        size, fps = text.lower().split("@")
        w, h = size.split("x")
        return (int(w), int(h)), float(fps)
    except ValueError:
        raise argparse.ArgumentTypeError(f"--replay wants WxH@FPS such as 1920x1080@60, not {text!r}") from None


def replay_main(args, folder: Path, disk: float, report: dict) -> None:
    writers = ["serial", "parallel"] if args.writer == "both" else [args.writer]
    print(f"\nreplay card, {args.seconds:g} s each; sensors {'on' if args.sensors else 'off'}, "
          f"preview {'on' if args.preview else 'off'}")
    print(f"  {'probe':<24} {'writer':<8} {'recorded':>13} {'share':>8} {'queue':>6} {'MB/s':>7} {'disk':>7} {'writer CPU':>10}")
    for size, fps in args.replay:
        for writer in writers:
            p = folder / f"replay-{size[0]}x{size[1]}-{fps:g}-{writer}.h5"
            result = record_replay(p, args.seconds, size, fps, writer=writer, sensors=args.sensors, preview=args.preview)
            row = replay_row(p, result, size=size, fps=fps, seconds=args.seconds, writer=writer,
                             sensors=args.sensors, preview=args.preview, disk=disk)
            report["runs"].append(row)
            print_replay(row)
            p.unlink()


def completeness(path: Path) -> dict:
    out = {}
    with Recording.open(path) as rec:
        truth = rec.sim_truth() or {}
        for name in rec.streams:
            s = rec.stream(name)
            seq = s.seq
            n = len(s.t_ns)
            produced = int(seq.max() - seq.min() + 1) if seq is not None and n else n
            true = truth.get(name, {}).get("true_t_ns")
            if name == "video" and true is not None and n > 1:
                # a simulated card that cannot render in time skips frames without numbering
                # them, as a V4L2 card overwrites its buffers: count by the nominal rate
                produced = max(produced, int(round((true[-1] - true[0]) * 1e-9 * s.nominal_rate_hz)) + 1)
            row = {"recorded": n, "produced": produced, "ratio": n / produced if produced else float("nan")}
            if true is not None and n:
                err = np.abs(s.t_ns - true) * 1e-6
                naive = np.abs(s.recv_ns - true) * 1e-6
                row.update(err_p50=np.percentile(err, 50), err_p99=np.percentile(err, 99), err_max=err.max(),
                           naive_p50=np.percentile(naive, 50), naive_p99=np.percentile(naive, 99))
            out[name] = row
        out["_bytes"] = path.stat().st_size
        out["_duration"] = max(float(rec.stream(n).t_ns[-1]) for n in rec.streams) * 1e-9
    return out


def print_table(title: str, comp: dict, final) -> None:
    print(f"\n{title}")
    print(f"  {'stream':<6} {'recorded':>9} {'produced':>9} {'ratio':>8} {'dropped':>8} {'queue':>6}"
          f" {'err p50':>8} {'err p99':>8} {'naive p50':>9} {'naive p99':>9}  (ms)")
    for name, row in comp.items():
        if name.startswith("_"):
            continue
        st = final.streams[name]
        extra = ""
        if "err_p50" in row:
            extra = f" {row['err_p50']:8.3f} {row['err_p99']:8.3f} {row['naive_p50']:9.3f} {row['naive_p99']:9.3f}"
        print(f"  {name:<6} {row['recorded']:>9} {row['produced']:>9} {row['ratio'] * 100:7.2f}% {st.dropped:>8}"
              f" {st.queue_drops:>6}{extra}")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--seconds", type=float, default=60.0)
    ap.add_argument("--short", type=float, default=15.0, help="seconds of each rate probe")
    ap.add_argument("--out", type=Path, default=None, help="folder for the files (default: a temp folder)")
    ap.add_argument("--replay", type=parse_replay, action="append", metavar="WxH@FPS",
                    help="run only the replay-card probe at this size and rate (repeatable)")
    ap.add_argument("--writer", choices=("serial", "parallel", "both"), default="both",
                    help="replay probe: lz4 inside h5py's write, in worker threads, or both in turn (default)")
    ap.add_argument("--sensors", action="store_true", help="replay probe: IMU 200 Hz and F/T 1000 Hz twins alongside")
    ap.add_argument("--preview", action="store_true", help="replay probe: an offscreen video preview drawing at 25 Hz")
    ap.add_argument("--json", type=Path, default=None, help="also write the figures to this JSON file")
    ap.add_argument("--paper-only", action="store_true",
                    help="only the paper-rates run (timestamps, live and re-timed), not the rate probes")
    args = ap.parse_args()
    tmp = tempfile.TemporaryDirectory(prefix="usdemo-bench-")
    folder = args.out or Path(tmp.name)
    folder.mkdir(parents=True, exist_ok=True)
    print(f"usdemo acquisition benchmark: {os.cpu_count()} cores, files in {folder}")
    report = {"bench": "acquire", "machine": machine(), "runs": []}
    disk = disk_write_mb_s(folder)
    report["disk_mb_per_s"] = disk
    print(f"raw disk write speed (fsync): {disk:.0f} MB/s; load average {report['machine']['loadavg'][0]:.2f}")
    if args.replay:
        replay_main(args, folder, disk, report)
        report["disk_mb_per_s_after"] = disk_write_mb_s(folder)
        _write_json(args.json, report)
        tmp.cleanup()
        return

    # 1 + 2: the paper's rates with clock faults on the IMU and F/T twins
    path = folder / "paper-rates.h5"
    final, writer_cpu, wall, proc = record(
        path, args.seconds, video_size=(640, 480), video_fps=60.0, imu_hz=200.0, ft_hz=1000.0,
        simulation={"faults_imu": CLOCK_FAULTS, "faults_ft": CLOCK_FAULTS},
    )
    comp = completeness(path)
    mb_s = comp["_bytes"] / 1e6 / comp["_duration"]
    print_table(f"paper rates, {args.seconds:g} s: video 640x480@60, IMU 200 Hz, F/T 1000 Hz;"
                " IMU and F/T with 100 ppm drift, 1 s offset, 0.1-8 ms delay", comp, final)
    print(f"  file {comp['_bytes'] / 1e6:.0f} MB, {mb_s:.1f} MB/s written ({mb_s / disk * 100:.1f}% of the raw disk speed)")
    print(f"  writer thread CPU {writer_cpu / wall * 100:.1f}% of one core; whole process (rig + twins + renderer) "
          f"{proc / wall * 100:.0f}% of one core")
    row = sim_row("paper rates", path, comp, final, seconds=args.seconds, disk=disk,
                  writer_cpu_share=writer_cpu / wall, process_cpu_share=proc / wall)
    # the offline re-timing pass on the same file: live against refitted, against the truth
    from usdemo.recording.retime import retime

    rt = retime(path)
    print("  after `usdemo retime` (whole-session fit), error vs truth p50 / p99 (ms):")
    for name, r in rt.streams.items():
        print(f"    {name:<4} live {r.error_live_p50_ms:.3f} / {r.error_live_p99_ms:.3f}  ->  retimed "
              f"{r.error_p50_ms:.3f} / {r.error_p99_ms:.3f}")
        row["streams"][name].update(retimed_err_p50_ms=r.error_p50_ms, retimed_err_p99_ms=r.error_p99_ms,
                                    retimed_drift_ppm=r.drift_ppm)
    report["runs"].append(row)
    if args.paper_only:
        _write_json(args.json, report)
        tmp.cleanup()
        return

    # 3: highest sustained rates
    print("\nhighest sustained rates (each probe alone):")
    for fps in (30.0, 60.0, 120.0):
        p = folder / f"replay1080-{fps:g}.h5"
        result = record_replay(p, args.short, (1920, 1080), fps)
        row = replay_row(p, result, size=(1920, 1080), fps=fps, seconds=args.short, writer="parallel",
                         sensors=False, preview=False, disk=disk)
        report["runs"].append(row)
        v = row["streams"]["video"]
        print(f"  recorder, 1920x1080 @ {fps:g} fps from a replay card: {v['recorded']}/{v['produced']} frames "
              f"({v['recorded_fraction'] * 100:.2f}%), {row['file_mb_per_s']:.0f} MB/s to disk, "
              f"queue drops {v['queue_drops']}")
        p.unlink()
    for fps in (30.0, 60.0):
        p = folder / f"video1080-{fps:g}.h5"
        final, _, _, _ = record(p, args.short, video_size=(1920, 1080), video_fps=fps, imu_hz=200.0, ft_hz=1000.0,
                                simulation={})
        c = completeness(p)
        v = c["video"]
        print(f"  simulated card (renders the phantom live), 1920x1080 @ {fps:g} fps: {v['recorded']}/{v['produced']} frames ({v['ratio'] * 100:.2f}%),"
              f" {c['_bytes'] / 1e6 / c['_duration']:.0f} MB/s, queue drops {final.streams['video'].queue_drops}")
        report["runs"].append(sim_row(f"simulated card 1920x1080@{fps:g}", p, c, final, seconds=args.short, disk=disk))
    for rate in (1000.0, 2000.0, 4000.0, 7000.0):
        p = folder / f"ft-{rate:g}.h5"
        final, _, _, _ = record(p, args.short, video_size=(320, 240), video_fps=30.0, imu_hz=200.0, ft_hz=rate,
                                simulation={})
        c = completeness(p)
        f = c["ft"]
        print(f"  F/T {rate:g} Hz: {f['recorded']}/{f['produced']} records ({f['ratio'] * 100:.2f}%),"
              f" dropped {final.streams['ft'].dropped}, corrected p99 {f.get('err_p99', float('nan')):.3f} ms")
        report["runs"].append(sim_row(f"F/T {rate:g} Hz", p, c, final, seconds=args.short, disk=disk))
    _write_json(args.json, report)
    tmp.cleanup()


def sim_row(probe: str, path: Path, comp: dict, final, *, seconds: float, disk: float, **extra) -> dict:
    """A simulated-rig run as plain numbers (per stream, as in replay_row)."""
    on_disk = stream_bytes(path)
    streams = {}
    for name, row in comp.items():
        if name.startswith("_"):
            continue
        st = final.streams[name]
        entry = {"recorded": row["recorded"], "produced": row["produced"], "recorded_fraction": row["ratio"],
                 "queue_drops": st.queue_drops, "dropped_upstream": st.dropped,
                 "mb_per_s": on_disk[name] / 1e6 / comp["_duration"]}
        for key in ("err_p50", "err_p99", "err_max", "naive_p50", "naive_p99"):
            if key in row:
                entry[key + "_ms"] = float(row[key])
        streams[name] = entry
    file_mb_s = comp["_bytes"] / 1e6 / comp["_duration"]
    return {"probe": probe, "seconds": seconds, "writer": "parallel", "streams": streams, "file_mb_per_s": file_mb_s,
            "disk_fraction": file_mb_s / disk, "loadavg_after": list(os.getloadavg()), **extra}


def _write_json(path: Path | None, report: dict) -> None:
    if path is None:
        return
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(report, indent=1, default=float) + "\n")
    print(f"figures written to {path}")


if __name__ == "__main__":
    threading.current_thread().name = "bench"
    main()
