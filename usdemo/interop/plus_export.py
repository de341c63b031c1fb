"""PLUS sequence files (``.igs.mha`` MetaImage, ``.igs.nrrd`` NRRD): what PLUS (fCal,
EditSequenceFile) and 3D Slicer's Sequences module (SlicerIGSIO) open.

The layout follows PlusLib/IGSIO's sequence writers: a 2D+t image (``DimSize = cols rows
frames``), ``UltrasoundImageOrientation`` (PLUS's two letters: the first says where the
probe's marked side is, ``M`` toward +x, the right of the picture, ``U`` toward -x, the
left; the second where the far side is, ``F`` toward +y, down; usdemo's rows run from the
skin down, so ``F``), and per-frame fields ``Seq_FrameNNNN_<name>`` with the frame number
zero-padded to four digits:

- ``Timestamp``: the frame time in seconds on the recording clock;
- ``ProbeToReferenceTransform``: 16 numbers, row-major 4x4, the IMU's rotation
  (probe -> IMU reference) with zero translation (an IMU measures no position), and
  ``ProbeToReferenceTransformStatus``: OK where the frame lies between two pose samples
  at most 0.1 s apart (the rule of ``Recording.frame_samples``), else INVALID with the
  identity matrix, as PLUS writes a transform it does not have;
- ``ProbeWrench`` (Fx Fy Fz N, Tx Ty Tz N*m, probe frame) and ``ProbeWrenchStatus``;
- ``ImageStatus`` (MetaImage) / ``Status`` (NRRD), as the IGSIO writers name them.

:func:`read_sequence` parses such a file back (used by the round-trip tests).
"""

from __future__ import annotations

import dataclasses
import gzip
import shutil
import zlib
from pathlib import Path

import numpy as np
from scipy.spatial.transform import Rotation

import usdemo
from usdemo.interop._output import frame_blocks, frame_pose_force, new_file
from usdemo.interop.ros_messages import InteropError
from usdemo.jobs import Job, Progress, should_stop

FORMATS = {".mha": "mha", ".nrrd": "nrrd"}
# PLUS's UltrasoundImageOrientation for a picture whose top row is at the probe: the
# probe's marked side on the right of the picture (M, +x) or on its left (U, -x).
ORIENTATIONS = {"right": "MF", "left": "UF"}


@dataclasses.dataclass
class SequenceFile:
    header: dict[str, str]
    frame_fields: list[dict[str, str]]
    frames: np.ndarray  # (N, rows, cols, channels) uint8

    def timestamps(self) -> np.ndarray:
        return np.array([float(f["Timestamp"]) for f in self.frame_fields])

    def transforms(self, name: str = "ProbeToReferenceTransform") -> np.ndarray:
        return np.array([[float(v) for v in f[name].split()] for f in self.frame_fields]).reshape(-1, 4, 4)


def format_of(path) -> str:
    suffix = Path(path).suffix.lower()
    if suffix not in FORMATS:
        raise InteropError(f"{path}: a PLUS sequence file ends in .igs.mha (MetaImage) or .igs.nrrd (NRRD)")
    return FORMATS[suffix]


def _matrix_text(quat_wxyz: np.ndarray, valid: np.ndarray) -> list[str]:
    """Row-major 4x4 text per frame; the identity where the pose is not valid (PLUS's INVALID)."""
    m = np.zeros((len(quat_wxyz), 4, 4))
    m[:, 3, 3] = 1.0
    ok = np.isfinite(quat_wxyz).all(axis=1) & np.asarray(valid, bool)
    m[~ok, :3, :3] = np.eye(3)
    if ok.any():
        m[ok, :3, :3] = Rotation.from_quat(quat_wxyz[ok], scalar_first=True).as_matrix()
    return [" ".join(f"{v:.9g}" for v in row.reshape(-1)) for row in m]


def _frame_fields(rec, gray: bool) -> tuple[list[list[tuple[str, str]]], dict[str, str]]:
    t_ns, quat, wrench, pose_ok, force_ok = frame_pose_force(rec)
    has_pose, has_force = "imu" in rec.streams, "ft" in rec.streams
    matrices = _matrix_text(quat, pose_ok) if has_pose else None
    rows = []
    for i in range(len(t_ns)):
        fields = [("FrameNumber", str(i)), ("Timestamp", f"{t_ns[i] * 1e-9:.9f}")]
        if has_pose:
            fields += [("ProbeToReferenceTransform", matrices[i]),
                       ("ProbeToReferenceTransformStatus", "OK" if pose_ok[i] else "INVALID")]
        if has_force:
            w = wrench[i] if force_ok[i] else np.zeros(6)
            fields += [("ProbeWrench", " ".join(f"{v:.9g}" for v in w)), ("ProbeWrenchStatus", "OK" if force_ok[i] else "INVALID")]
        rows.append(fields)
    spacing = rec.stream("video").attrs.get("pixel_spacing_mm")
    extra = {"UsdemoSessionId": str(rec.session_id), "UsdemoSubject": str(rec.subject),
             "UsdemoSoftware": f"usdemo {usdemo.__version__}", "UsdemoImage": "grayscale (luma of RGB)" if gray else "RGB"}
    if has_force:
        extra["ProbeWrenchUnits"] = "Fx Fy Fz N; Tx Ty Tz N*m; probe frame, +z pressing into the skin"
    if isinstance(spacing, str):
        import json

        spacing = json.loads(spacing)
    extra["_spacing"] = " ".join(f"{float(v):g}" for v in (spacing or (1, 1)))
    return rows, extra


def _pixels(frames: np.ndarray, gray: bool) -> bytes:
    return np.ascontiguousarray(_luma(frames) if gray else frames).tobytes()


def _luma(frames: np.ndarray) -> np.ndarray:
    return np.rint(frames.astype(np.float32) @ np.array([0.299, 0.587, 0.114], np.float32)).astype(np.uint8)[..., None]


def _header(fmt: str, n: int, h: int, w: int, channels: int, extra: dict, fields, compress: bool,
            compressed_size: int = 0, orientation: str = "MF") -> bytes:
    sx, sy = extra.pop("_spacing").split()
    kind = "RGB_COLOR" if channels == 3 else "BRIGHTNESS"
    lines = []
    if fmt == "mha":
        lines += ["ObjectType = Image", "NDims = 3", "AnatomicalOrientation = RAI", "BinaryData = True",
                  "BinaryDataByteOrderMSB = False", "CenterOfRotation = 0 0 0",
                  f"CompressedData = {'True' if compress else 'False'}",
                  *([f"CompressedDataSize = {compressed_size}"] if compress else []),
                  f"DimSize = {w} {h} {n}", f"ElementNumberOfChannels = {channels}", f"ElementSpacing = {sx} {sy} 1",
                  "ElementType = MET_UCHAR", "Kinds = domain domain list", "Offset = 0 0 0",
                  "TransformMatrix = 1 0 0 0 1 0 0 0 1",
                  f"UltrasoundImageOrientation = {orientation}", f"UltrasoundImageType = {kind}"]
        lines += [f"{k} = {v}" for k, v in extra.items()]
        for i, row in enumerate(fields):
            lines += [f"Seq_Frame{i:04d}_{k} = {v}" for k, v in row] + [f"Seq_Frame{i:04d}_ImageStatus = OK"]
        lines.append("ElementDataFile = LOCAL")
        return ("\n".join(lines) + "\n").encode("utf-8")
    vector = channels > 1
    lines += ["NRRD0004", "# Complete NRRD file format specification at:", "# http://teem.sourceforge.net/nrrd/format.html",
              f"# written by usdemo {usdemo.__version__}", "type: uint8", f"dimension: {4 if vector else 3}",
              "space dimension: 2", f"sizes: {f'{channels} ' if vector else ''}{w} {h} {n}",
              f"space directions: {'none ' if vector else ''}({sx},0) (0,{sy}) none",
              f"kinds: {'vector ' if vector else ''}domain domain list", "endian: little",
              f"encoding: {'gzip' if compress else 'raw'}", "space origin: (0,0)",
              f"ultrasound image orientation:={orientation}", f"ultrasound image type:={kind}"]
    lines += [f"{k}:={v}" for k, v in extra.items()]
    for i, row in enumerate(fields):
        lines += [f"Seq_Frame{i:04d}_{k}:={v}" for k, v in row] + [f"Seq_Frame{i:04d}_Status:=OK"]
    return ("\n".join(lines) + "\n\n").encode("utf-8")


def export_plus(recording, out, *, gray: bool = False, compress: bool = False, marker: str = "right",
                stop=None) -> Job[Path]:
    """Job: write recording ``recording`` as the PLUS sequence file ``out`` (.igs.mha or .igs.nrrd).

    ``marker``: where the probe's marked side is in the pictures, "right" (written as
    PLUS's MF) or "left" (UF, which PLUS and SlicerIGSIO flip to MF when they read it).
    """
    from usdemo.recording import Recording

    fmt = format_of(out)
    if marker not in ORIENTATIONS:
        raise InteropError(f"--marker {marker!r}: say where the probe's marked side is in the picture, right or left")
    orientation = ORIENTATIONS[marker]
    with Recording.open(recording) as rec:
        n = rec.n_frames
        if n == 0:
            raise InteropError(f"{recording}: has no video frames: a PLUS sequence needs images")
        h, w = rec.frame_shape
        fields, extra = _frame_fields(rec, gray)
        channels = 1 if gray else 3
        yield Progress("prepare", stage="header", message=f"{n} frames {w}x{h}")
        try:
            with new_file(out) as tmp:
                if fmt == "mha" and compress:
                    # MetaImage states the compressed size before the data: deflate to a side file first.
                    side = tmp.with_name(tmp.name + ".z")
                    try:
                        packer = zlib.compressobj(1)
                        with open(side, "wb") as body:
                            for start, block in frame_blocks(rec, n):
                                body.write(packer.compress(_pixels(block, gray)))
                                yield Progress("step", stage="frames", step=start + len(block), steps=n)
                                if should_stop(stop):
                                    raise _Stopped()
                            body.write(packer.flush())
                        with open(tmp, "wb") as raw, open(side, "rb") as body:
                            raw.write(_header(fmt, n, h, w, channels, extra, fields, True, side.stat().st_size, orientation))
                            shutil.copyfileobj(body, raw, 16 << 20)
                    finally:
                        side.unlink(missing_ok=True)
                else:
                    with open(tmp, "wb") as raw:
                        raw.write(_header(fmt, n, h, w, channels, extra, fields, compress, orientation=orientation))
                        # filename="": the gzip member would otherwise name the temporary .part file.
                        body = (gzip.GzipFile(filename="", fileobj=raw, mode="wb", compresslevel=1, mtime=0)
                                if compress else raw)
                        for start, block in frame_blocks(rec, n):
                            body.write(_pixels(block, gray))
                            yield Progress("step", stage="frames", step=start + len(block), steps=n)
                            if should_stop(stop):
                                raise _Stopped()
                        if compress:
                            body.close()
        except _Stopped:
            yield Progress("stopped", message=f"export stopped; {out} was not written")
            return None
    message = f"wrote {out}: {n} frames {w}x{h} {'gray' if gray else 'RGB'}, PLUS sequence ({fmt}, {orientation})"
    yield Progress("done", message=message, result=Path(out))
    return Path(out)


class _Stopped(Exception):
    pass


def read_sequence(path) -> SequenceFile:
    """Parse a PLUS sequence file (as written above, or by PLUS itself), raw or compressed."""
    path = Path(path)
    fmt = format_of(path)
    data = path.read_bytes()
    header: dict[str, str] = {}
    frames: dict[int, dict[str, str]] = {}
    pos = 0
    sep = " = " if fmt == "mha" else None
    while True:
        end = data.index(b"\n", pos)
        line = data[pos:end].decode("utf-8").rstrip("\r")
        pos = end + 1
        if fmt == "nrrd" and line == "":
            break
        if line.startswith("#") or line.startswith("NRRD"):
            continue
        if fmt == "mha":
            key, _, value = line.partition(sep)
        else:
            key, value = (line.split(":=", 1) if ":=" in line else line.split(": ", 1))
        key, value = key.strip(), value.strip()
        if key.startswith("Seq_Frame"):
            index, _, name = key[len("Seq_Frame"):].partition("_")
            frames.setdefault(int(index), {})[name] = value
        else:
            header[key] = value
        if fmt == "mha" and key == "ElementDataFile":
            break
    if fmt == "mha":
        w, h, n = (int(v) for v in header["DimSize"].split())
        channels = int(header.get("ElementNumberOfChannels", 1))
        body = zlib.decompress(data[pos:]) if header.get("CompressedData", "False").lower() == "true" else data[pos:]
    else:
        sizes = [int(v) for v in header["sizes"].split()]
        channels, (w, h, n) = (sizes[0], sizes[1:]) if len(sizes) == 4 else (1, sizes)
        body = gzip.decompress(data[pos:]) if header.get("encoding") in ("gzip", "gz") else data[pos:]
    pixels = np.frombuffer(body, dtype=np.uint8, count=n * h * w * channels).reshape(n, h, w, channels)
    return SequenceFile(header, [frames[i] for i in range(n)], pixels)
