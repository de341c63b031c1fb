"""Which filter should compress a recording's video frames? Measure, don't guess.

Writes B-mode-like frames through the real writer path (RecordingWriter, SWMR on, one
frame per chunk, time-based flushes) at 640x480 and 1920x1080 with each filter, and
prints the rate at which frames reach the disk (MiB/s of raw RGB, fsync included), the
rate one core sustains (raw MiB per CPU-second: what the filter costs the writer thread,
whatever else the machine is doing), the compression ratio, the read-back rate per
core, and the raw disk write rate measured in the same run (dd-like: 4 MiB blocks, fsync). The frames come from ``usdemo.sim.Phantom``
when it is importable, else (or with ``--frames synthetic``) from a speckle synthesizer.

    .venv/bin/python bench/compression.py [--dir DIR] [--mib 200] [--repeats 3]

The recorder needs 640x480@30 = 26 MiB/s, 1080p@30 = 178 MiB/s, 1080p@60 = 356 MiB/s.
"""

from __future__ import annotations

import argparse
import os
import statistics
import tempfile
import time
from pathlib import Path

import numpy as np
from scipy import ndimage

import _common  # noqa: F401  this checkout's usdemo first
from usdemo.recording import Recording, RecordingWriter

FILTERS = ("none", "lzf", "gzip-1", "blosc-lz4", "blosc-lz4+bitshuffle", "blosc-zstd-1", "zstd-1", "lz4")
SIZES = ((640, 480), (1920, 1080))
MIB = 1 << 20


def speckle_frame(rng: np.random.Generator, width: int, height: int) -> np.ndarray:
    """A B-mode-like RGB frame as a capture card grabs it from the scanner's screen.

    Fully developed speckle (the envelope of filtered complex Gaussian noise, i.e.
    Rayleigh, grain a few pixels long), log-compressed to 60 dB, inside a sector on a
    black screen; anechoic (dark) ellipses, bright interfaces, depth attenuation, and
    a few bright UI marks. Grey levels are copied to R, G and B as scanners do.
    """
    scale = height / 480
    yy, xx = np.mgrid[0:height, 0:width].astype(np.float32)
    cx, apex = width / 2, -0.15 * height
    r = np.hypot(xx - cx, yy - apex)
    theta = np.arctan2(xx - cx, yy - apex)
    sector = (r > 0.2 * height) & (r < 1.05 * height) & (np.abs(theta) < 0.62)
    sigma = (1.2 * scale, 2.5 * scale)  # axial finer than lateral, as a probe resolves
    iq = ndimage.gaussian_filter(rng.standard_normal((height, width)).astype(np.float32), sigma) + 1j * ndimage.gaussian_filter(
        rng.standard_normal((height, width)).astype(np.float32), sigma
    )
    envelope = np.abs(iq)
    tissue = 1.0 + 0.6 * ndimage.gaussian_filter(rng.standard_normal((height // 8, width // 8)), 3).repeat(8, 0).repeat(8, 1)[:height, :width]
    for _ in range(3):  # anechoic structures: vessels, cysts, the renal pelvis
        ex, ey = rng.uniform(0.3, 0.7) * width, rng.uniform(0.35, 0.85) * height
        ax, ay = rng.uniform(0.03, 0.1) * width, rng.uniform(0.03, 0.08) * height
        tissue = np.where(((xx - ex) / ax) ** 2 + ((yy - ey) / ay) ** 2 < 1, 0.05, tissue)
    for _ in range(2):  # bright, curved interfaces (capsule, fascia)
        depth = rng.uniform(0.35, 0.8) * height
        tissue = tissue + 3.0 * np.exp(-(((r - depth) / (2.5 * scale)) ** 2))
    attenuation = np.exp(-1.2 * r / height)
    amplitude = envelope * np.clip(tissue, 0.01, None) * attenuation
    db = 20 * np.log10(amplitude / amplitude[sector].max() + 1e-6)
    grey = np.clip((db + 60) / 60 * 255, 0, 255)
    grey = np.where(sector, grey, 0).astype(np.uint8)
    for k in range(12):  # UI text and depth marks
        y0, x0 = int((0.05 + 0.07 * k) * height), int(0.03 * width)
        grey[y0 : y0 + max(2, int(6 * scale)), x0 : x0 + int(rng.uniform(0.04, 0.12) * width)] = 230
    return np.repeat(grey[:, :, None], 3, axis=2)


def phantom_frames(width: int, height: int, count: int) -> list[np.ndarray] | None:
    """Frames of the project's phantom along a simulated demonstration (None: no phantom)."""
    try:
        from usdemo.sim import Phantom, demonstrate, make_subject
    except ImportError:
        return None
    subject = make_subject(1)
    demo = demonstrate(subject, count + 2.0, seed=0)
    phantom = Phantom(subject, seed=0)
    state = demo.state_at(np.arange(count) + 1.0)  # a second apart: varied views
    return [
        phantom.render(state.quat_wxyz[i], state.wrench[i], state.offset_mm[i], size=(height, width), frame_index=30 * i)
        for i in range(count)
    ]


def disk_write_mib_s(folder: Path, mib: int) -> float:
    """Raw sequential write rate with fsync, like ``dd bs=4M conv=fsync``."""
    block = np.random.default_rng(0).integers(0, 256, 4 * MIB, dtype=np.uint8).tobytes()
    path = folder / "dd.bin"
    start = time.perf_counter()
    with open(path, "wb") as fh:
        for _ in range(max(1, mib // 4)):
            fh.write(block)
        fh.flush()
        os.fsync(fh.fileno())
    elapsed = time.perf_counter() - start
    path.unlink()
    return max(1, mib // 4) * 4 / elapsed


def write_once(folder: Path, frames: list[np.ndarray], n: int, compression: str) -> dict:
    """Write n frames and read them back; wall and CPU seconds of each, and the file size.

    CPU seconds (this process, all threads) measure what a filter costs the writer
    thread whatever else the machine is doing; wall seconds include waiting for the disk.
    """
    h, w = frames[0].shape[:2]
    path = folder / f"bench-{compression}-{w}x{h}-{time.monotonic_ns()}.h5"
    wall, cpu = time.perf_counter(), time.process_time()
    writer = RecordingWriter(path, subject="bench", frame_shape=(h, w), streams={"video": {}}, compression=compression, swmr=True)
    for i in range(n):
        writer.append("video", frames[i % len(frames)], i * 33_333_333)
    writer.close()
    fd = os.open(path, os.O_RDONLY)
    os.fsync(fd)
    os.close(fd)
    out = {"write_wall": time.perf_counter() - wall, "write_cpu": time.process_time() - cpu, "size": path.stat().st_size}
    with Recording.open(path) as rec:
        wall, cpu = time.perf_counter(), time.process_time()
        for i in range(n):
            rec.frame(i)
        out |= {"read_wall": time.perf_counter() - wall, "read_cpu": time.process_time() - cpu}
    path.unlink()
    return out


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--dir", type=Path, default=None, help="folder on the disk recordings go to (default: a temp folder)")
    parser.add_argument("--mib", type=int, default=200, help="raw MiB of frames per measurement (default 200)")
    parser.add_argument("--repeats", type=int, default=3, help="measurements per filter and size; the median is shown")
    parser.add_argument("--filters", nargs="+", default=list(FILTERS))
    parser.add_argument("--frames", choices=("auto", "phantom", "synthetic"), default="auto",
                        help="frame content: the phantom's renderer, the speckle synthesizer, or the phantom if importable")
    args = parser.parse_args()
    with tempfile.TemporaryDirectory(dir=args.dir) as tmp:
        folder = Path(tmp)
        disk = statistics.median(disk_write_mib_s(folder, 256) for _ in range(args.repeats))
        print(f"raw disk write (4 MiB blocks, fsync): {disk:.0f} MiB/s  [{folder}]")
        print(f"cpu cores: {os.cpu_count()}, load average: {' '.join(f'{v:.1f}' for v in os.getloadavg())}")
        for width, height in SIZES:
            frames = phantom_frames(width, height, 8) if args.frames != "synthetic" else None
            source = "usdemo.sim.Phantom"
            if frames is None and args.frames == "phantom":
                parser.error("usdemo.sim.Phantom is not importable")
            if frames is None:
                rng = np.random.default_rng(1)
                frames = [speckle_frame(rng, width, height) for _ in range(8)]
                source = "synthetic speckle"
            n = max(8, int(args.mib * MIB / frames[0].nbytes))
            print(f"\n{width}x{height} RGB, {n} frames ({n * frames[0].nbytes / MIB:.0f} MiB raw), frames from {source}")
            print(f"{'filter':<22}{'write MiB/s':>12}{'MiB/s/core':>12}{'fps/core':>10}{'ratio':>8}{'read MiB/s/core':>17}")
            runs: dict[str, list[dict]] = {name: [] for name in args.filters}
            for _ in range(args.repeats):  # round-robin, so a busy spell hits every filter alike
                for name in args.filters:
                    runs[name].append(write_once(folder, frames, n, name))
            raw = n * frames[0].nbytes
            for name, r in runs.items():
                wall = raw / MIB / statistics.median(x["write_wall"] for x in r)
                core = raw / MIB / statistics.median(x["write_cpu"] for x in r)
                read = raw / MIB / statistics.median(x["read_cpu"] for x in r)
                ratio = raw / statistics.median(x["size"] for x in r)
                fps = core * MIB / frames[0].nbytes
                print(f"{name:<22}{wall:>12.0f}{core:>12.0f}{fps:>10.0f}{ratio:>8.2f}{read:>17.0f}", flush=True)
        print(f"\nload average at the end: {' '.join(f'{v:.1f}' for v in os.getloadavg())}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
