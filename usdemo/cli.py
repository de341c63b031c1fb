"""The ``usdemo`` command line.

Parsers are built here; each command's implementation lives in ``usdemo.commands.*``
and is imported only when that command runs, so ``usdemo --help`` is instant and the CLI
never loads Qt unless the GUI is asked for.
"""

from __future__ import annotations

import argparse
import importlib
import sys

from usdemo import __version__
from usdemo.commands.argtypes import frame_size as _size
from usdemo.commands.argtypes import positive as _positive
from usdemo.errors import UsdemoError


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="usdemo",
        description="Learn ultrasound scanning skills from human demonstrations: "
        "record (video, probe pose, contact force), label, train, guide. "
        "With no hardware configured, a simulated patient and rig are used.",
    )
    parser.add_argument("--version", action="version", version=f"usdemo {__version__}")
    parser.add_argument("--debug", action="store_true", help="show full tracebacks on errors")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")

    p = sub.add_parser(
        "simulate",
        help="write a recording straight from the scanning phantom",
        description="Write a recording of a simulated sonographer scanning a simulated subject "
        "(the phantom), with the ground truth per frame (q* and the true label) under /sim/.",
    )
    p.add_argument("out", metavar="OUT.h5", help="recording to write (never overwritten)")
    p.add_argument("--subject", type=_positive(int), default=1, metavar="K", help="simulated subject number (default 1)")
    p.add_argument("--seconds", type=_positive(float), default=60.0, metavar="S", help="duration in seconds (default 60)")
    p.add_argument("--seed", type=int, default=0, metavar="N", help="random seed; same seed, same file (default 0)")
    p.add_argument("--video-fps", type=_positive(float), default=30.0, metavar="HZ", help="video frame rate (default 30)")
    p.add_argument("--imu-hz", type=_positive(float), default=200.0, metavar="HZ", help="IMU rate (default 200)")
    p.add_argument("--ft-hz", type=_positive(float), default=1000.0, metavar="HZ", help="force/torque rate (default 1000)")
    p.add_argument("--size", type=_size, default=(320, 240), metavar="WxH", help="video frame size (default 320x240)")
    p.add_argument("--operator", default="simulated sonographer", help="operator name stored in the file")
    p.add_argument("--notes", default="", help="free-text notes (no patient names)")
    p.add_argument("--compression", default="default", help="video compression filter (see docs/recording-format.md)")
    p.add_argument("--no-noise", action="store_true", help="store the true pose and force without sensor noise")
    p.set_defaults(handler="usdemo.commands.simulate:run")

    p = sub.add_parser(
        "info",
        help="describe a recording: streams, rates, gaps, drops, metadata",
        description="Print a recording's streams (sample counts, duration, achieved vs nominal "
        "rate, gaps and drops), metadata and events.",
    )
    p.add_argument("files", nargs="+", metavar="FILE.h5")
    p.add_argument("--json", action="store_true", help="machine-readable output")
    p.set_defaults(handler="usdemo.commands.info:run")

    p = sub.add_parser(
        "record",
        help="record a scanning session from a rig (simulated when none is given)",
        description="Record video, probe orientation (IMU) and contact force (F/T) into a new "
        "HDF5 file. With --simulate, or with no --rig, the simulated rig is used. Ctrl-C stops "
        "cleanly and leaves a valid file.",
    )
    p.add_argument("out", metavar="OUT.h5", help="recording to write (never overwritten)")
    p.add_argument("--rig", metavar="RIG.toml", help="rig file (docs/rig.md); default: the simulated rig")
    p.add_argument("--simulate", action="store_true", help="use the simulated rig (the default when no --rig)")
    p.add_argument("--duration", type=_positive(float), metavar="S", help="stop after S seconds (default: until Ctrl-C)")
    p.add_argument("--subject", default=None, help="subject pseudonym (never a patient's name); default SIM-<k> on the simulated rig")
    p.add_argument("--operator", default="", help="who scans")
    p.add_argument("--notes", default="", help="free-text notes (no patient names)")
    p.add_argument("--sim-subject", type=_positive(int), default=1, metavar="K", help="simulated rig: phantom subject number (default 1)")
    p.add_argument("--sim-seed", type=int, default=0, metavar="N", help="simulated rig: seed (default 0)")
    p.add_argument("--video-size", type=_size, default=(640, 480), metavar="WxH", help="simulated rig: frame size (default 640x480)")
    p.add_argument("--video-fps", type=_positive(float), default=60.0, metavar="HZ", help="simulated rig: frame rate (default 60)")
    p.add_argument("--imu-hz", type=_positive(float), default=200.0, metavar="HZ", help="simulated rig: IMU rate (default 200)")
    p.add_argument("--ft-hz", type=_positive(float), default=1000.0, metavar="HZ", help="simulated rig: F/T rate (default 1000)")
    p.add_argument("--sim-motion", choices=("demonstration", "periodic"), default="demonstration",
                   help="simulated rig: a sonographer's demonstration, or a periodic rocking for calibrate-time")
    p.add_argument("--sim-video-latency-ms", type=float, default=0.0, metavar="MS",
                   help="simulated rig: constant video latency to inject (for validating calibrate-time)")
    p.add_argument("--compression", default="default",
                   help="video filter: lz4 (default), zstd-1, none, ... (docs/recording-format.md)")
    p.add_argument("--quiet", action="store_true", help="no live status line")
    p.set_defaults(handler="usdemo.commands.record:run")

    p = sub.add_parser(
        "calibrate-time",
        help="measure the video-vs-pose lag from a recording of a periodic probe motion",
        description="Temporal calibration (PLUS's method): rock the probe periodically (5-15 deg at "
        "about 1 Hz, target in view) for 10-30 s, then cross-correlate the image motion with the "
        "pose. --rig RIG.toml --write stores the lag as [calibration] video_lag_ms.",
    )
    p.add_argument("file", metavar="FILE.h5")
    p.add_argument("--rig", metavar="RIG.toml", help="rig file to update with --write")
    p.add_argument("--write", action="store_true", help="write the lag into the rig file")
    p.add_argument("--max-lag-ms", type=_positive(float), default=400.0, help="largest lag searched (default 400; keep under half the rocking period)")
    p.add_argument("--stream", choices=("video", "ft"), default="video",
                   help="which stream's lag behind the pose: video (default) or ft (rock the probe while pressing); "
                   "--write stores it as video_lag_ms or ft_lag_ms")
    p.add_argument("--json", action="store_true", help="machine-readable output")
    p.set_defaults(handler="usdemo.commands.record:calibrate_time")

    p = sub.add_parser(
        "retime",
        help="refine a finished recording's timestamps with a clock fit over the whole session",
        description="While recording, each sample is stamped from the samples before it. After the "
        "recording, the stored device clock and receive times of every sample are fitted again over "
        "windows centred on each sample. The refined times go into /<stream>/t_ns, the live ones are "
        "kept in /<stream>/t_ns_live; device_t and recv_ns are never changed. Running it again gives "
        "the same result.",
    )
    p.add_argument("file", metavar="FILE.h5")
    p.add_argument("--dry-run", action="store_true", help="report what would change; write nothing")
    p.add_argument("--window-s", type=_positive(float), default=60.0, help="fit window in seconds (default 60)")
    p.add_argument("--json", action="store_true", help="machine-readable output")
    p.set_defaults(handler="usdemo.commands.record:retime")

    p = sub.add_parser(
        "recover",
        help="make a recording left by a crash open with plain h5py",
        description="usdemo reads a crashed recording as it is; other tools refuse it until its "
        "'open for writing' flags are cleared. This clears them in place (one byte and a checksum), "
        "or with --to writes a clean copy and leaves FILE untouched.",
    )
    p.add_argument("file", metavar="FILE.h5")
    p.add_argument("--to", metavar="NEW.h5", help="write a clean copy here instead of changing FILE")
    p.add_argument("--compression", help="with --to: re-encode the video, e.g. gzip-1 for tools without hdf5plugin")
    p.set_defaults(handler="usdemo.commands.record:recover")

    p = sub.add_parser("devices", help="list serial ports and cameras present",
                       description="List the serial ports (IMU) and video capture devices this machine has.")
    p.add_argument("--probe", action="store_true", help="also open each camera to read its default size and rate (slow)")
    p.set_defaults(handler="usdemo.commands.record:devices")

    p = sub.add_parser(
        "simdev",
        help="run one simulated device on its own (for testing a rig or another client)",
        description="Run one simulated device twin that speaks the real device's protocol, driven by "
        "a simulated scan, until Ctrl-C.",
    )
    p.add_argument("kind", choices=("imu", "ft", "video", "igtl"))
    p.add_argument("--subject", type=_positive(int), default=1, metavar="K", help="phantom subject (default 1)")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--rate", type=_positive(float), help="sample rate in Hz (imu 200, ft 1000, video/igtl 30 fps)")
    p.add_argument("--port", type=int, help="ft: UDP port (49152); igtl: TCP port (18944)")
    p.add_argument("--http-port", type=int, default=8080, help="ft: port of netftapi2.xml (default 8080)")
    p.add_argument("--protocol", choices=("frame", "frame-q30", "csv"), default="frame", help="imu: wire format")
    p.add_argument("--link", help="imu: stable path of the serial port (default: a temporary folder)")
    p.add_argument("--out", metavar="FILE", help="video: replay file to write (default simulated.avi)")
    p.add_argument("--duration", type=_positive(float), default=60.0, help="video: seconds to write (default 60)")
    p.add_argument("--size", type=_size, default=(640, 480), metavar="WxH", help="video/igtl frame size")
    p.add_argument("--loss", type=float, default=0.0, help="fault: chance a sample/datagram is lost")
    p.add_argument("--duplicate", type=float, default=0.0, help="fault: chance a datagram is duplicated (ft)")
    p.add_argument("--reorder", type=float, default=0.0, help="fault: chance a datagram is reordered (ft)")
    p.add_argument("--garbage", type=float, default=0.0, help="fault: chance of garbage bytes before a frame (imu)")
    p.add_argument("--crc-errors", type=float, default=0.0, help="fault: chance a frame is corrupted (imu)")
    p.add_argument("--disconnect-at", type=float, help="fault: unplug at this scan time (s)")
    p.add_argument("--reconnect-after", type=float, default=1.0, help="fault: stay unplugged this long (s)")
    p.add_argument("--clock-offset", type=float, default=0.0, help="fault: device clock offset (s)")
    p.add_argument("--drift-ppm", type=float, default=0.0, help="fault: device clock drift (ppm)")
    p.add_argument("--delay-ms", type=float, nargs=2, default=(0.0, 0.0), metavar=("MIN", "MAX"), help="fault: transport delay range")
    p.set_defaults(handler="usdemo.commands.simdev:run")

    p = sub.add_parser(
        "demo",
        help="run the whole pipeline on the simulated rig (no hardware needed)",
        description="Simulate a small study on the phantom and walk it through every stage "
        "that is available, printing what each produced.",
    )
    p.add_argument("folder", nargs="?", default="usdemo-demo", help="study folder to create (default ./usdemo-demo)")
    p.add_argument("--subjects", type=_positive(int), default=8,
                   help="number of simulated subjects (default 8: the model trains on the first ones, the last two "
                        "choose its checkpoint and test it)")
    p.add_argument("--seconds", type=_positive(float), default=15.0, help="seconds per recording (default 15)")
    p.add_argument("--video-fps", type=_positive(float), default=6.0,
                   help="frame rate of the simulated recordings (default 6: more subjects rather than more frames)")
    p.add_argument("--seed", type=int, default=0)
    p.set_defaults(handler="usdemo.commands.demo:run")

    from usdemo.commands.gui import add_parser as add_gui_parser
    from usdemo.commands.interop import add_parsers as add_interop_parsers
    from usdemo.commands.simulate_study import add_parser as add_simulate_study_parser
    from usdemo.commands.guide import add_parsers as add_guide_parsers
    from usdemo.commands.labels import add_parser as add_labels_parser
    from usdemo.commands.model import add_parsers as add_model_parsers

    add_simulate_study_parser(sub)
    add_labels_parser(sub)
    add_model_parsers(sub)
    add_interop_parsers(sub)
    add_guide_parsers(sub)
    add_gui_parser(sub)
    return parser


def _resolve(spec: str):
    module, _, func = spec.partition(":")
    return getattr(importlib.import_module(module), func)


def main(argv: list[str] | None = None) -> int:
    from usdemo.commands.interop import legacy_export

    parser = build_parser()
    args = parser.parse_args(legacy_export(list(sys.argv[1:] if argv is None else argv)))
    if args.command is None:  # plain `usdemo` opens the app
        args = parser.parse_args(["gui"] if not args.debug else ["--debug", "gui"])
    try:
        return int(_resolve(args.handler)(args) or 0)
    except UsdemoError as exc:
        if args.debug:
            raise
        print(f"usdemo: {exc}", file=sys.stderr)
        return exc.exit_code
    except KeyboardInterrupt:
        print("usdemo: interrupted", file=sys.stderr)
        return 130
    except BrokenPipeError:
        return 0
    except Exception as exc:  # a bug, not bad input: keep the one-line contract, offer the trace
        if args.debug:
            raise
        print(f"usdemo: internal error: {type(exc).__name__}: {exc} (rerun with --debug for the traceback)", file=sys.stderr)
        return 1


if __name__ == "__main__":
    raise SystemExit(main())
