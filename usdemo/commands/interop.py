"""``usdemo import bag|dicom`` and ``usdemo export onnx|plus|mcap|csv|h5``: other tools' files.

Each handler drives one job of :mod:`usdemo.interop` with :func:`usdemo.jobs.run_in_terminal`
and prints the job's closing sentence. Importing this module loads neither rosbags,
pydicom nor mcap: the handlers import them when they run.
"""

from __future__ import annotations

import sys

from usdemo.commands.argtypes import number

EXPORT_FORMATS = ("onnx", "plus", "mcap", "csv", "h5")
_PSEUDONYM = "subject pseudonym stored in the recording (e.g. S07); never a patient's name"


def add_parsers(sub) -> None:
    """Add ``import`` and the ``export`` family to an argparse subparsers object."""
    p = sub.add_parser("import", help="bring a ROS bag or a DICOM cine in as a recording",
                       description="Write another tool's recording as a new usdemo recording (format v1; "
                       "nothing is overwritten). See docs/interop.md.")
    kinds = p.add_subparsers(dest="import_kind", metavar="KIND", required=True)

    b = kinds.add_parser("bag", help="a ROS 1 .bag, a ROS 2 bag folder (sqlite3 or mcap) or an .mcap file",
                         description="Import the video topic (sensor_msgs/Image or CompressedImage) and optionally "
                         "an Imu and a WrenchStamped/Wrench topic. Times come from header.stamp; where stamps are "
                         "zero or go backwards the bag's receive time is used and the file records it in its events. "
                         "No ROS installation is needed.")
    b.add_argument("bag", metavar="BAG")
    b.add_argument("out", nargs="?", metavar="OUT.h5", help="recording to write (never overwritten)")
    b.add_argument("--list", action="store_true", help="list the bag's topics, types, message counts and rates, and stop")
    b.add_argument("--video-topic", metavar="T", help="sensor_msgs/Image or CompressedImage topic (required to import)")
    b.add_argument("--imu-topic", metavar="T", help="sensor_msgs/Imu topic: the probe orientation")
    b.add_argument("--ft-topic", metavar="T", help="geometry_msgs/WrenchStamped (or Wrench) topic: the contact force")
    b.add_argument("--subject", metavar="PSEUDONYM", help=_PSEUDONYM + " (required to import)")
    b.add_argument("--operator", default="", help="who scanned (may be empty)")
    b.add_argument("--notes", default="", help="free-text notes (no patient names)")
    b.add_argument("--compression", default="default", help="video filter (default lz4; see docs/recording-format.md)")
    b.set_defaults(handler="usdemo.commands.interop:import_bag")

    d = kinds.add_parser("dicom", help="a multi-frame ultrasound cine (.dcm)",
                         description="Import a DICOM cine's frames as a video-only recording (RGB, YBR_FULL, "
                         "YBR_FULL_422, MONOCHROME2; compressed ones where a pydicom decoder is installed). Frame "
                         "times come from Frame Time, Frame Time Vector or Cine Rate. No patient identifier is "
                         "copied: the subject is the pseudonym given with --subject.")
    d.add_argument("dicom", metavar="FILE.dcm")
    d.add_argument("out", metavar="OUT.h5", help="recording to write (never overwritten)")
    d.add_argument("--subject", required=True, metavar="PSEUDONYM", help=_PSEUDONYM + " (required)")
    d.add_argument("--operator", default="", help="who scanned (may be empty)")
    d.add_argument("--notes", default="", help="free-text notes (no patient names)")
    d.add_argument("--fps", type=number(float, low=1e-6), metavar="HZ", help="frame rate, where the file states none (overrides it)")
    d.add_argument("--compression", default="default", help="video filter (default lz4)")
    d.set_defaults(handler="usdemo.commands.interop:import_dicom")

    p = sub.add_parser("export", help="write a model (onnx) or a recording (plus, mcap, csv, h5) for other tools",
                       description="Export a trained model to ONNX, or a recording to a PLUS sequence file "
                       "(3D Slicer, PLUS), MCAP (Foxglove, ROS 2), per-frame CSV or a portable HDF5 copy. "
                       "See docs/interop.md.")
    fmts = p.add_subparsers(dest="export_format", metavar="FORMAT", required=True)

    o = fmts.add_parser("onnx", help="a trained model as ONNX (needs the 'onnx' extra)",
                        description="Write an ONNX graph: inputs image (B,3,H,W) RGB in [0,1], pose (B,4) wxyz, "
                        "wrench (B,6); outputs logits (B,2) and p_good (B,). Checked against onnxruntime when installed.")
    o.add_argument("checkpoint", metavar="CKPT")
    o.add_argument("out", metavar="MODEL.onnx")
    o.add_argument("--opset", type=number(int, low=9), default=17)
    o.add_argument("--no-check", action="store_true", help="skip the onnxruntime comparison")
    o.set_defaults(handler="usdemo.commands.model:export")

    s = fmts.add_parser("plus", help="a PLUS sequence file (.igs.mha or .igs.nrrd) for 3D Slicer and PLUS",
                        description="Frames with a per-frame ProbeToReferenceTransform (the IMU rotation), its "
                        "status, Timestamp, ImageStatus and the force as ProbeWrench.")
    s.add_argument("recording", metavar="REC.h5")
    s.add_argument("out", metavar="OUT.igs.mha", help="ends in .mha (MetaImage) or .nrrd (NRRD); never overwritten")
    s.add_argument("--gray", action="store_true", help="write 8-bit grayscale (BRIGHTNESS) instead of RGB")
    s.add_argument("--compress", action="store_true", help="compress the frames (zlib for .igs.mha, gzip encoding for .igs.nrrd), as PLUS does")
    s.add_argument("--marker", choices=("right", "left"), default="right",
                   help="where the probe's marked side is in the pictures: right (written as PLUS's MF, the default) "
                   "or left (UF; PLUS and 3D Slicer flip such frames to MF when they read them)")
    s.set_defaults(handler="usdemo.commands.interop:export_plus")

    m = fmts.add_parser("mcap", help="MCAP with ROS 2 messages, for Foxglove and ROS 2",
                        description="Images, IMU orientation and wrench on ROS 2 message schemas, labels and events "
                        "as String topics; log times from the recording clock (UTC).")
    m.add_argument("recording", metavar="REC.h5")
    m.add_argument("out", metavar="OUT.mcap")
    m.add_argument("--images", choices=("png", "jpeg", "raw"), default="png",
                   help="png (lossless CompressedImage, default), jpeg (smaller, lossy) or raw (Image rgb8)")
    m.add_argument("--jpeg-quality", type=number(int, low=1, high=100), default=90, metavar="Q")
    m.add_argument("--study", metavar="DIR", help="study folder holding the labels (default: the recording's)")
    m.set_defaults(handler="usdemo.commands.interop:export_mcap")

    c = fmts.add_parser("csv", help="per-frame CSV: time, pose, force, merged and per-annotator labels",
                        description="Write OUT_DIR/frames.csv (one row per frame) and OUT_DIR/events.csv.")
    c.add_argument("recording", metavar="REC.h5")
    c.add_argument("out", metavar="OUT_DIR", help="a new folder")
    c.add_argument("--study", metavar="DIR", help="study folder holding the labels (default: the recording's)")
    c.set_defaults(handler="usdemo.commands.interop:export_csv")

    h = fmts.add_parser("h5", help="a copy of a recording, e.g. --portable for MATLAB and HDFView",
                        description="Copy a recording to a new file. --portable re-encodes the video with gzip, "
                        "which every HDF5 tool reads without plugins (the default lz4 needs hdf5plugin).")
    h.add_argument("recording", metavar="REC.h5")
    h.add_argument("out", metavar="OUT.h5")
    group = h.add_mutually_exclusive_group(required=True)
    group.add_argument("--portable", action="store_true", help="video in gzip-1: readable by any HDF5 tool")
    group.add_argument("--compression", help="video in this filter instead (see docs/recording-format.md)")
    h.set_defaults(handler="usdemo.commands.interop:export_h5")


def legacy_export(argv: list[str]) -> list[str]:
    """``usdemo export CKPT MODEL.onnx`` (the old form) as ``usdemo export onnx ...``, saying so."""
    i = next((k for k, a in enumerate(argv) if not a.startswith("-")), None)
    if i is None or argv[i] != "export" or i + 1 >= len(argv):
        return argv
    nxt = argv[i + 1]
    if nxt in EXPORT_FORMATS or nxt.startswith("-"):
        return argv
    print("usdemo: `usdemo export CKPT MODEL.onnx` is now `usdemo export onnx CKPT MODEL.onnx`", file=sys.stderr)
    return argv[: i + 1] + ["onnx"] + argv[i + 1:]


def _require(*modules: str) -> None:
    """A one-line error naming the missing packages of the 'interop' extra, before any work."""
    import importlib.util

    from usdemo.errors import ConfigError

    pip = {"rosbags": "rosbags", "pydicom": "pydicom", "mcap": "mcap", "mcap_ros2": "mcap-ros2-support"}
    missing = [pip[m] for m in modules if importlib.util.find_spec(m) is None]
    if missing:
        raise ConfigError(f"this needs {', '.join(missing)}: pip install 'usdemo[interop]' (or pip install {' '.join(missing)})")


def _run(job, desc: str) -> int:
    from usdemo.jobs import run_in_terminal

    last = {}
    run_in_terminal(job, desc=desc, on_progress=lambda p: last.update(message=p.message) if p.final else None)
    if last.get("message"):
        print(last["message"])
    return 0


def import_bag(args) -> int:
    from usdemo.errors import ConfigError
    from usdemo.interop import bag_import

    _require("rosbags")
    if args.list:
        print(bag_import.format_topics(args.bag, bag_import.list_topics(args.bag)))
        return 0
    missing = [flag for flag, value in (("OUT.h5", args.out), ("--video-topic", args.video_topic),
                                        ("--subject", args.subject)) if not value]
    if missing:
        raise ConfigError(f"importing a bag needs {', '.join(missing)} (see the topics with `usdemo import bag {args.bag} --list`)")
    job = bag_import.import_bag(args.bag, args.out, video_topic=args.video_topic, imu_topic=args.imu_topic,
                                ft_topic=args.ft_topic, subject=args.subject, operator=args.operator,
                                notes=args.notes, compression=args.compression)
    return _run(job, "import")


def import_dicom(args) -> int:
    from usdemo.interop.dicom_import import import_dicom as job_of

    _require("pydicom")
    # What is and is not copied is said once, in the closing line: an error stays one line.
    return _run(job_of(args.dicom, args.out, subject=args.subject, operator=args.operator, notes=args.notes,
                       fps=args.fps, compression=args.compression), "import")


def export_plus(args) -> int:
    from usdemo.interop.plus_export import export_plus as job_of

    return _run(job_of(args.recording, args.out, gray=args.gray, compress=args.compress, marker=args.marker), "export")


def export_mcap(args) -> int:
    from usdemo.interop.mcap_export import export_mcap as job_of

    _require("mcap", "mcap_ros2", "rosbags")
    return _run(job_of(args.recording, args.out, images=args.images, jpeg_quality=args.jpeg_quality, study=args.study), "export")


def export_csv(args) -> int:
    from usdemo.interop.csv_export import export_csv as job_of

    return _run(job_of(args.recording, args.out, study=args.study), "export")


def export_h5(args) -> int:
    from usdemo.interop.portable import PORTABLE_FILTER, export_h5 as job_of

    return _run(job_of(args.recording, args.out, compression=PORTABLE_FILTER if args.portable else args.compression), "export")
