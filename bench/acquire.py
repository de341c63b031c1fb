"""Acquisition benchmark on the simulated rig (prints figures; not a test).

1. The paper's rates (video 640x480 @ 60 fps, IMU 200 Hz, F/T 1000 Hz) for --seconds
   (default 60): samples recorded / produced per stream, drops, writer CPU share, MB/s
   written against the raw disk write speed measured in the same run.
2. Timestamp error against /sim/<stream>/true_t_ns, p50 / p99, corrected vs naive
   (receive time), with 100 ppm drift, 1 s offset and 0.1-8 ms random transport delay
   injected into the IMU and F/T twins.
3. Highest sustained rates: video 1920x1080 at 30 and 60 fps; F/T at 1000-7000 Hz.

Usage: python bench/acquire.py [--seconds 60] [--short 15] [--out DIR]
"""

from __future__ import annotations

import argparse
import os
import tempfile
import threading
import time
from pathlib import Path

import numpy as np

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


def record_replay(path: Path, seconds: float, size, fps):
    card = ReplayCard(size, fps)
    rec = Recorder(path, {"video": card}, subject="SIM-01", preroll_s=0.5)
    return run_to_end(rec.run(duration_s=seconds, status_interval_s=1.0))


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
    args = ap.parse_args()
    tmp = tempfile.TemporaryDirectory(prefix="usdemo-bench-")
    folder = args.out or Path(tmp.name)
    folder.mkdir(parents=True, exist_ok=True)
    print(f"usdemo acquisition benchmark: {os.cpu_count()} cores, files in {folder}")
    disk = disk_write_mb_s(folder)
    print(f"raw disk write speed (fsync): {disk:.0f} MB/s")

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

    # 3: highest sustained rates
    print("\nhighest sustained rates (each probe alone):")
    for fps in (30.0, 60.0, 120.0):
        p = folder / f"replay1080-{fps:g}.h5"
        final = record_replay(p, args.short, (1920, 1080), fps)
        c = completeness(p)
        v = c["video"]
        # frames the full queue refused at the end lie past the last recorded sequence number
        qd = final.streams["video"].queue_drops
        produced = max(v["produced"], v["recorded"] + qd)
        print(f"  recorder, 1920x1080 @ {fps:g} fps from a replay card: {v['recorded']}/{produced} frames "
              f"({v['recorded'] / produced * 100:.2f}%), {c['_bytes'] / 1e6 / c['_duration']:.0f} MB/s to disk, "
              f"queue drops {qd}")
        p.unlink()
    for fps in (30.0, 60.0):
        p = folder / f"video1080-{fps:g}.h5"
        final, _, _, _ = record(p, args.short, video_size=(1920, 1080), video_fps=fps, imu_hz=200.0, ft_hz=1000.0,
                                simulation={})
        c = completeness(p)
        v = c["video"]
        print(f"  simulated card (renders the phantom live), 1920x1080 @ {fps:g} fps: {v['recorded']}/{v['produced']} frames ({v['ratio'] * 100:.2f}%),"
              f" {c['_bytes'] / 1e6 / c['_duration']:.0f} MB/s, queue drops {final.streams['video'].queue_drops}")
    for rate in (1000.0, 2000.0, 4000.0, 7000.0):
        p = folder / f"ft-{rate:g}.h5"
        final, _, _, _ = record(p, args.short, video_size=(320, 240), video_fps=30.0, imu_hz=200.0, ft_hz=rate,
                                simulation={})
        c = completeness(p)
        f = c["ft"]
        print(f"  F/T {rate:g} Hz: {f['recorded']}/{f['produced']} records ({f['ratio'] * 100:.2f}%),"
              f" dropped {final.streams['ft'].dropped}, corrected p99 {f.get('err_p99', float('nan')):.3f} ms")
    tmp.cleanup()


if __name__ == "__main__":
    threading.current_thread().name = "bench"
    main()
