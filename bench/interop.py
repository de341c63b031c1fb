"""How fast do the imports and exports run? Time each on one simulated recording.

    .venv/bin/python bench/interop.py [--seconds 20] [--size 640x480] [--repeats 3] [--json FILE]

Simulates a recording with the phantom (30 fps video, 200 Hz IMU, 1 kHz force), then
times, each ``--repeats`` times (median reported), every exporter and the import of
the MCAP export back as a bag, through the same job functions the CLI drives. Prints a
table (frames per second of wall time and of process CPU time, output size) and writes
JSON naming the git commit and the inputs. Run it under ``nice`` on a shared machine:
the CPU figures are the ones to compare.
"""

from __future__ import annotations

import argparse
import json
import statistics
import sys
import tempfile
import time
from pathlib import Path

from _common import git_commit
from usdemo.jobs import run_to_end


def _size(text: str) -> tuple[int, int]:
    w, h = text.lower().split("x")
    return int(w), int(h)


def _bytes(path: Path) -> int:
    return sum(p.stat().st_size for p in path.rglob("*") if p.is_file()) if path.is_dir() else path.stat().st_size


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--seconds", type=float, default=20.0)
    parser.add_argument("--size", type=_size, default=(640, 480), metavar="WxH")
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--json", type=Path, help="write the results here")
    args = parser.parse_args()

    from usdemo.interop.bag_import import import_bag
    from usdemo.interop.csv_export import export_csv
    from usdemo.interop.mcap_export import export_mcap
    from usdemo.interop.plus_export import export_plus
    from usdemo.interop.portable import export_h5
    from usdemo.recording import Recording
    from usdemo.sim.record import SimulateConfig, simulate_recording

    work = Path(tempfile.mkdtemp(prefix="usdemo-bench-interop-"))
    rec = work / "scan.h5"
    for _ in simulate_recording(rec, SimulateConfig(subject=1, seconds=args.seconds, size=args.size, seed=0)):
        pass
    with Recording.open(rec) as r:
        n_frames = r.n_frames
        samples = {name: r.stream(name).n for name in r.streams}
    topics = {"video_topic": "/usdemo/image/compressed", "imu_topic": "/usdemo/imu", "ft_topic": "/usdemo/wrench"}
    cases = {
        "export plus .igs.mha": lambda out: export_plus(rec, out.with_suffix(".igs.mha")),
        "export plus .igs.mha --compress": lambda out: export_plus(rec, out.with_suffix(".igs.mha"), compress=True),
        "export plus .igs.nrrd --compress": lambda out: export_plus(rec, out.with_suffix(".igs.nrrd"), compress=True),
        "export mcap (png)": lambda out: export_mcap(rec, out.with_suffix(".mcap")),
        "export mcap (jpeg)": lambda out: export_mcap(rec, out.with_suffix(".mcap"), images="jpeg"),
        "export csv": lambda out: export_csv(rec, out),
        "export h5 --portable": lambda out: export_h5(rec, out.with_suffix(".h5")),
    }
    mcap = work / "for-import.mcap"
    run_to_end(export_mcap(rec, mcap))
    cases["import bag (the png mcap)"] = lambda out: import_bag(mcap, out.with_suffix(".h5"), subject="S01", **topics)

    rows = []
    for name, make in cases.items():
        walls, cpus, size = [], [], 0
        for k in range(args.repeats):
            out = work / f"{len(rows)}-{k}"
            t0, c0 = time.perf_counter(), time.process_time()
            result = run_to_end(make(out))
            walls.append(time.perf_counter() - t0)
            cpus.append(time.process_time() - c0)
            size = _bytes(Path(result.path if hasattr(result, "path") else result))
        wall, cpu = statistics.median(walls), statistics.median(cpus)
        rows.append({"case": name, "wall_s": wall, "cpu_s": cpu, "frames_per_s_wall": n_frames / wall,
                     "frames_per_s_cpu": n_frames / cpu, "output_mib": size / 2**20})
    print(f"{n_frames} frames {args.size[0]}x{args.size[1]}, {samples}, median of {args.repeats}")
    print(f"| {'case':<34} | wall s | CPU s | frames/s wall | frames/s CPU | output MiB |")
    print(f"|{'-' * 36}|-------:|------:|--------------:|-------------:|-----------:|")
    for r in rows:
        print(f"| {r['case']:<34} | {r['wall_s']:6.2f} | {r['cpu_s']:5.2f} | {r['frames_per_s_wall']:13.0f} | "
              f"{r['frames_per_s_cpu']:12.0f} | {r['output_mib']:10.1f} |")
    if args.json:
        args.json.write_text(json.dumps({
            "commit": git_commit()["commit"], "inputs": {"seconds": args.seconds, "size": list(args.size), "repeats": args.repeats,
                                            "frames": n_frames, "samples": samples, "source": "usdemo.sim phantom, subject 1, seed 0"},
            "python": sys.version.split()[0], "rows": rows}, indent=2) + "\n", encoding="utf-8")
        print(f"wrote {args.json}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
