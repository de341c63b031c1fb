"""``usdemo simulate``: a recording straight from the phantom."""

from __future__ import annotations

from pathlib import Path

from usdemo.errors import ConfigError, RecordingError
from usdemo.jobs import run_in_terminal


def run(args) -> int:
    from usdemo.sim.record import SimulateConfig, simulate_recording

    out = Path(args.out)
    if out.exists():
        raise RecordingError(f"{out}: already exists; usdemo never overwrites a recording, choose another name")
    if not out.parent.exists():
        raise ConfigError(f"{out}: folder {out.parent} does not exist; create it first")
    cfg = SimulateConfig(
        subject=args.subject, seconds=args.seconds, seed=args.seed, video_fps=args.video_fps,
        imu_hz=args.imu_hz, ft_hz=args.ft_hz, size=tuple(args.size), operator=args.operator,
        notes=args.notes, compression=args.compression, noise=not args.no_noise,
    )  # fmt: skip
    seen = []  # the job's records: the first says the file exists, the last what was written

    def keep(event) -> None:
        seen[1:] = [event]  # keeps the first and the latest

    try:
        run_in_terminal(simulate_recording(out, cfg), desc=f"simulate {out.name}", unit="frame", on_progress=keep)
    except BaseException:
        # A half-written simulated file is worth nothing and would be mistaken for data.
        if seen:
            out.unlink(missing_ok=True)
        raise
    print(seen[-1].message)
    return 0
