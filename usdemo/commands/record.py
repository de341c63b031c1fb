"""``usdemo record``, ``usdemo recover`` and ``usdemo devices``."""

from __future__ import annotations

import glob
import os
import signal
import sys
import threading
from pathlib import Path

from usdemo.errors import ConfigError, RecordingError


def _rig_config(args):
    from usdemo.acquire.rig import load_rig, simulated_config

    if args.rig and args.simulate:
        raise ConfigError("give either --rig RIG.toml or --simulate, not both")
    if args.rig:
        return load_rig(args.rig)
    cfg = simulated_config(video_size=tuple(args.video_size), video_fps=args.video_fps, imu_hz=args.imu_hz,
                           ft_hz=args.ft_hz, subject=args.sim_subject, seed=args.sim_seed, motion=args.sim_motion)
    if args.sim_video_latency_ms:
        cfg.devices["video"]["latency_ms"] = args.sim_video_latency_ms
    return cfg


class _StopOnSignal:
    """Ctrl-C and SIGTERM stop the recording cleanly instead of killing it."""

    def __init__(self):
        self.event = threading.Event()
        self.signum = None  # the signal that stopped the recording, if one did
        self._old = {}

    def __enter__(self):
        for sig in (signal.SIGINT, signal.SIGTERM):
            self._old[sig] = signal.signal(sig, self._handle)
        return self.event

    def _handle(self, signum, frame):
        if self.event.is_set():  # a second Ctrl-C: the user insists
            raise KeyboardInterrupt
        self.signum = signum
        self.event.set()

    def __exit__(self, *exc):
        for sig, old in self._old.items():
            signal.signal(sig, old)


def run(args) -> int:
    from usdemo.acquire.recorder import Recorder
    from usdemo.jobs import run_to_end
    from usdemo.rig import build_rig

    out = Path(args.out)
    if out.exists():
        raise RecordingError(f"{out}: already exists; a recording is never overwritten, choose a new name")
    cfg = _rig_config(args)
    subject = args.subject
    if subject is None:
        if not cfg.simulated:
            raise ConfigError("--subject PSEUDONYM is required with a real rig (a pseudonym, never the patient's name)")
        subject = f"SIM-{int(cfg.simulation.get('subject', 1)):02d}"
    tty = sys.stdout.isatty() and not args.quiet
    stopper = _StopOnSignal()
    with build_rig(cfg) as rig, stopper as stop:
        recorder = Recorder(out, rig.devices, subject=subject, operator=args.operator, notes=args.notes,
                            truth=rig.truth, lag_ms=cfg.lag_ms(), roi=rig.roi,
                            compression=args.compression)
        print(f"recording {out} from the {cfg.name}" + (" (Ctrl-C stops)" if args.duration is None else ""), flush=True)
        final = []

        def show(event) -> None:
            status = event.detail
            if event.final:
                final.append(event)
            elif tty:
                print("\r" + status.line()[:200].ljust(200), end="", flush=True)
            elif not args.quiet and int(status.elapsed_s * 2) % 10 == 0:
                print(status.line(), flush=True)

        status = run_to_end(recorder.run(duration_s=args.duration, stop=stop), show)
        if tty:
            print()
    if final:
        print(final[-1].message)
    if status is not None and status.error:
        raise RecordingError(f"{out}: recording stopped early: {status.error}; the file keeps everything written before")
    # Ctrl-C still closes the file properly, and exits 130 as an interrupted command does.
    return 130 if stopper.signum == signal.SIGINT else 0


def recover(args) -> int:
    from usdemo.recording import recover as do_recover

    if args.compression and not args.to:
        raise ConfigError("--compression needs --to NEW.h5: the original is never re-encoded in place")
    result = do_recover(args.file, to=args.to, compression=args.compression)
    counts = ", ".join(f"{k} {v}" for k, v in result.samples.items())
    if result.action == "none":
        print(f"{result.path}: nothing to recover, the file was closed properly ({counts})")
    else:
        state = "complete" if result.complete else "cut off by the crash; every flushed sample kept"
        print(f"{result.path}: {result.detail} ({state}): {counts}")
    return 0


def devices(args) -> int:
    """Serial ports through pyserial, cameras through V4L2 device nodes (and OpenCV with --probe)."""
    from serial.tools import list_ports

    ports = sorted(list_ports.comports(), key=lambda p: p.device)
    print("serial ports (IMU):")
    if not ports:
        print("  none found")
    for p in ports:
        desc = p.description if p.description and p.description != "n/a" else ""
        ids = f" [{p.vid:04x}:{p.pid:04x}]" if p.vid is not None and p.pid is not None else ""
        print(f"  {p.device}  {desc}{ids}".rstrip())
    print("cameras / capture cards (video):")
    nodes = sorted(glob.glob("/dev/video*"), key=lambda s: (len(s), s))
    if not nodes:
        print("  none found" + ("" if sys.platform.startswith("linux") else " (listing needs Linux V4L2; try --probe)"))
    for node in nodes:
        name = _v4l2_name(node)
        line = f"  {node}  {name}".rstrip()
        if args.probe:
            line += "  " + _probe_camera(node)
        print(line)
    return 0


def _v4l2_name(node: str) -> str:
    path = Path("/sys/class/video4linux") / os.path.basename(node) / "name"
    try:
        return path.read_text().strip()
    except OSError:
        return ""


def _probe_camera(node: str) -> str:
    import cv2

    cap = cv2.VideoCapture(node, cv2.CAP_V4L2)
    try:
        if not cap.isOpened():
            return "(cannot open: busy or not a capture node)"
        w, h = int(cap.get(cv2.CAP_PROP_FRAME_WIDTH)), int(cap.get(cv2.CAP_PROP_FRAME_HEIGHT))
        return f"default {w}x{h} @ {cap.get(cv2.CAP_PROP_FPS):g} fps"
    finally:
        cap.release()


def calibrate_time(args) -> int:
    import dataclasses
    import json

    from usdemo.acquire.temporal import calibrate_ft_recording, calibrate_recording, write_lag_to_rig

    if args.write and not args.rig:
        raise ConfigError("--write needs --rig RIG.toml: the rig file to store the lag in")
    if args.rig and not Path(args.rig).is_file():
        raise ConfigError(f"{args.rig}: rig file not found")
    stream = getattr(args, "stream", "video")
    if stream == "ft":
        est = calibrate_ft_recording(args.file, max_lag_s=args.max_lag_ms / 1e3)
        text = est.summary().replace("video lag", "F/T lag").replace(" frames,", " F/T samples,")
    else:
        est = calibrate_recording(args.file, max_lag_s=args.max_lag_ms / 1e3)
        text = est.summary()
    key = f"{stream}_lag_ms"
    if args.json:
        # NaN (too short to say) is written as null: standard JSON has no NaN
        fields = {k: (None if isinstance(v, float) and v != v else v) for k, v in dataclasses.asdict(est).items()}
        print(json.dumps(fields, indent=2, allow_nan=False))
    else:
        print(text)
    if args.write:
        write_lag_to_rig(args.rig, est.lag_ms, key=key)
        print(f"wrote [calibration] {key} = {est.lag_ms:.2f} to {args.rig}")
    elif not args.json:
        print(f"to apply it: add {key} = {est.lag_ms:.2f} under [calibration] in the rig file, or rerun with --rig RIG.toml --write")
    return 0


def retime(args) -> int:
    import dataclasses
    import json

    from usdemo.recording.retime import retime as do_retime

    result = do_retime(args.file, write=not args.dry_run, window_s=args.window_s)
    if args.json:
        print(json.dumps({"path": str(result.path), "written": result.written,
                          "streams": {k: dataclasses.asdict(v) for k, v in result.streams.items()}}, indent=2))
        return 0
    if not result.streams:
        print(f"{result.path}: no stream has a device clock to refit; nothing changed")
        return 0
    for r in result.streams.values():
        print(r.line())
    if result.written:
        print(f"{result.path}: refined times written to /<stream>/t_ns; the live ones kept in /<stream>/t_ns_live")
    else:
        print(f"{result.path}: dry run, nothing written")
    return 0
