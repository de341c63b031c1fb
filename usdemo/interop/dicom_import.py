"""A DICOM ultrasound cine (multi-frame) into a usdemo recording, through pydicom.

Only the video comes over: a cine has no probe pose or contact force, so the recording
has one stream. Frame times come from Frame Time (ms per frame), Frame Time Vector (ms
since the previous frame) or Cine Rate (frames/s), in that order, or from ``fps``.

Nothing that identifies the patient is copied: no names, IDs, birth dates, study
dates, institution or UIDs, and no part of the file's path (PACS exports are often named
by the patient or by the SOP Instance UID). Provenance is the SHA-256 of the file's bytes,
which tells a researcher holding the source which file it was and nobody else anything.
The subject is the pseudonym the caller gives. What is
kept describes the images only (modality, manufacturer and model, photometric
interpretation, transfer syntax, the physical size of a pixel where the file states
it), so a researcher can tell how the frames were made.
"""

from __future__ import annotations

import dataclasses
import os
from pathlib import Path

import numpy as np

from usdemo.errors import RecordingError
from usdemo.interop.provenance import file_sha256  # noqa: F401  (re-exported: usdemo.interop.dicom_import.file_sha256)
from usdemo.interop.ros_messages import InteropError
from usdemo.jobs import Job, Progress, should_stop

PHOTOMETRIC = ("RGB", "YBR_FULL", "YBR_FULL_422", "MONOCHROME2", "MONOCHROME1")
# Transfer syntax family -> the packages that give pydicom a decoder for it.
_PACKAGES = {
    "JPEG Baseline": "pillow or pylibjpeg + pylibjpeg-libjpeg",
    "JPEG Extended": "pillow or pylibjpeg + pylibjpeg-libjpeg",
    "JPEG Lossless": "pylibjpeg + pylibjpeg-libjpeg",
    "JPEG-LS": "pylibjpeg + pylibjpeg-libjpeg (or pyjpegls)",
    "JPEG 2000": "pylibjpeg + pylibjpeg-openjpeg (or pillow)",
    "High-Throughput JPEG 2000": "pylibjpeg + pylibjpeg-openjpeg",
    "RLE": "nothing more (pydicom decodes RLE itself); update pydicom",
}
# Descriptive header fields copied as video stream attributes (none identify anyone).
_KEPT = ("Modality", "Manufacturer", "ManufacturerModelName", "SOPClassUID", "PhotometricInterpretation",
         "BitsStored", "SamplesPerPixel")


@dataclasses.dataclass
class DicomImportResult:
    path: Path
    frames: int
    frame_time_source: str
    message: str


def _read(path: Path):
    import pydicom
    from pydicom.errors import InvalidDicomError

    if not path.is_file():
        raise InteropError(f"{path}: no such file: check the path")
    try:
        return pydicom.dcmread(path)
    except InvalidDicomError:
        # pydicom's own text ends in "Use force=True": advice for programmers, and forcing
        # a file without a DICOM header would only fail later with a worse message.
        raise InteropError(f"{path}: not a DICOM file (no 'DICM' preamble or file meta header): "
                           "export the cine from the scanner or PACS as DICOM") from None
    except (OSError, ValueError, EOFError, AttributeError, KeyError) as exc:
        raise InteropError(f"{path}: not a DICOM file that can be read ({_first_line(exc)})") from None


def _first_line(exc: BaseException) -> str:
    """An exception's text as one line, without pydicom's advice to force reading."""
    import re

    text = str(exc).strip().splitlines()[0] if str(exc).strip() else type(exc).__name__
    return re.sub(r"\s*\(?[Uu]se force=True.*$", "", text) or type(exc).__name__


def frame_times_ns(ds, n: int, fps: float | None, path: Path) -> tuple[np.ndarray, str]:
    """(n,) frame times in ns from the start, and which field gave them."""
    if fps is not None:
        return np.rint(np.arange(n) * 1e9 / fps).astype(np.int64), f"--fps {fps:g}"
    vector = ds.get("FrameTimeVector")
    if ds.get("FrameTime") not in (None, ""):
        ms = float(ds.FrameTime)
        if ms > 0:
            return np.rint(np.arange(n) * ms * 1e6).astype(np.int64), f"Frame Time {ms:g} ms"
    if vector not in (None, ""):
        values = np.atleast_1d(np.asarray(vector, dtype=np.float64))
        if len(values) == n and np.all(values[1:] > 0):
            # Each entry is the time since the previous frame (the first is 0).
            t_ms = np.cumsum(values)
            return np.rint((t_ms - t_ms[0]) * 1e6).astype(np.int64), "Frame Time Vector"
        raise InteropError(f"{path}: Frame Time Vector has {len(values)} entries for {n} frames (or a non-positive one): give --fps")
    for field in ("CineRate", "RecommendedDisplayFrameRate"):
        rate = ds.get(field)
        if rate not in (None, "") and float(rate) > 0:
            return np.rint(np.arange(n) * 1e9 / float(rate)).astype(np.int64), f"{field} {float(rate):g}/s"
    raise InteropError(f"{path}: states no frame timing (Frame Time, Frame Time Vector or Cine Rate): give --fps")


def _decoder_check(ds, path: Path) -> None:
    from pydicom.pixels import get_decoder

    tsyntax = ds.file_meta.TransferSyntaxUID
    if not tsyntax.is_compressed:
        return
    try:
        decoder = get_decoder(tsyntax)
    except NotImplementedError:
        raise InteropError(f"{path}: its pixel data use {tsyntax.name}, which pydicom cannot decode; "
                           "export the cine from the scanner uncompressed or as JPEG baseline") from None
    if not decoder.is_available:
        family = next((k for k in sorted(_PACKAGES, key=len, reverse=True) if k.lower() in tsyntax.name.lower()), None)
        need = _PACKAGES.get(family) or ", ".join(decoder.missing_dependencies) or "a pydicom pixel data plugin"
        raise InteropError(f"{path}: its frames are compressed as {tsyntax.name} and no decoder for it is installed: "
                           f"pip install {need}")


def _to_rgb(frame: np.ndarray, photometric: str, bits: int) -> np.ndarray:
    if frame.dtype != np.uint8:
        top = (1 << bits) - 1 if bits else int(frame.max()) or 1
        frame = np.clip(np.rint(frame.astype(np.float32) * (255.0 / top)), 0, 255).astype(np.uint8)
    if frame.ndim == 2:
        if photometric == "MONOCHROME1":
            frame = 255 - frame
        frame = np.repeat(frame[:, :, None], 3, axis=2)
    return np.ascontiguousarray(frame)


def import_dicom(dcm, out, *, subject: str, operator: str = "", notes: str = "", fps: float | None = None,
                 compression: str = "default", stop=None) -> Job[DicomImportResult]:
    """Job: write the cine's frames as a new video-only recording ``out``."""
    from pydicom.pixels import iter_pixels

    from usdemo.recording import RecordingWriter

    path, out = Path(dcm), Path(out)
    if out.exists():
        raise RecordingError(f"{out}: already exists; recordings are never overwritten: choose a new name")
    if not subject or not subject.strip():
        raise InteropError("a subject pseudonym is required (--subject S07): patient names and IDs are never copied from DICOM")
    if fps is not None and not fps > 0:
        raise InteropError(f"--fps must be > 0, got {fps}")
    ds = _read(path)
    if "PixelData" not in ds:
        raise InteropError(f"{path}: holds no image (no Pixel Data): give an ultrasound cine")
    photometric = str(ds.get("PhotometricInterpretation", ""))
    if photometric not in PHOTOMETRIC:
        raise InteropError(f"{path}: photometric interpretation {photometric!r} is not supported (usdemo reads {', '.join(PHOTOMETRIC)})")
    n = int(ds.get("NumberOfFrames", 1) or 1)
    rows, cols = int(ds.Rows), int(ds.Columns)
    t_ns, timing = frame_times_ns(ds, n, fps, path)
    _decoder_check(ds, path)
    attrs = {k: str(ds.get(k)) for k in _KEPT if ds.get(k) not in (None, "")}
    attrs["transfer_syntax"] = ds.file_meta.TransferSyntaxUID.name
    attrs["frame_timing"] = timing
    regions = ds.get("SequenceOfUltrasoundRegions")
    if regions:
        r = regions[0]
        if r.get("PhysicalUnitsXDirection") == 3 and r.get("PhysicalDeltaX") is not None:  # 3 = cm
            attrs["pixel_spacing_mm"] = [float(r.PhysicalDeltaX) * 10, float(r.get("PhysicalDeltaY", r.PhysicalDeltaX)) * 10]
    burned = str(ds.get("BurnedInAnnotation", "") or "not stated").upper()
    attrs["burned_in_annotation"] = burned
    rate = 1e9 / float(np.median(np.diff(t_ns))) if n > 1 else 0.0
    # Never the path: a PACS export's name is often the patient's name, ID or birth date.
    sha = file_sha256(path)
    writer = RecordingWriter(
        out, subject=subject, operator=operator, notes=notes, frame_shape=(rows, cols), compression=compression,
        streams={"video": {"source": f"dicom sha256:{sha}", "nominal_rate_hz": round(rate, 3), "attrs": attrs}},
        extra_attrs={"imported_from": f"DICOM {attrs.get('Modality', '')} cine, sha256 {sha}".replace("  ", " "),
                     "import_clock": f"t_ns from {timing}; t0_utc_ns is the import time (DICOM dates are not copied)"},
    )
    try:
        writer.event(0, "import", f"imported from a DICOM file (sha256 {sha}) by usdemo import dicom; "
                                  "no patient identifiers and no part of its path copied")
        if burned != "NO":
            writer.event(0, "warning", f"Burned In Annotation: {burned}; the frames are copied as they are and may show "
                                       "text the scanner drew on them: check them before sharing")
        bits = int(ds.get("BitsStored", 8) or 8)
        yield Progress("prepare", stage="decode", message=f"{n} frames, {photometric}, {attrs['transfer_syntax']}")
        frames = iter_pixels(ds, as_rgb=True)
        for i in range(n):
            try:
                frame = next(frames)
            except StopIteration:
                raise InteropError(f"{path}: holds {i} frames where its Number of Frames says {n}: the file is damaged") from None
            except (ValueError, RuntimeError, NotImplementedError, AttributeError, KeyError) as exc:
                raise InteropError(f"{path}: frame {i} of {n} cannot be decoded ({_first_line(exc)}): "
                                   "the file is damaged or its header does not match its pixel data") from None
            writer.append("video", _to_rgb(np.asarray(frame), photometric, bits), int(t_ns[i]))
            if (i + 1) % 10 == 0 or i + 1 == n:
                yield Progress("step", stage="import", step=i + 1, steps=n)
            if should_stop(stop):
                _discard(writer, out)
                yield Progress("stopped", message=f"import stopped; {out} was not written")
                return None
        writer.set_counters("video", {"received": n})
        writer.close()
    except BaseException:
        _discard(writer, out)
        raise
    message = (f"wrote {out}: {n} frames {cols}x{rows} ({timing}), subject stored as {subject.strip()!r}; "
               "no patient name, ID, date or institution is copied from the DICOM header, nor any part of its path")
    if burned != "NO":
        message += (f"; Burned In Annotation is {burned}: text drawn on the frames is kept as it is, "
                    "check the frames before sharing them")
    result = DicomImportResult(out, n, timing, message)
    yield Progress("done", message=message, result=result)
    return result


def _discard(writer, out: Path) -> None:
    """Throw away a half-written import: the output name was free when we began."""
    if writer._closed:
        return
    writer.abort()
    try:
        os.unlink(out)
    except FileNotFoundError:
        pass
