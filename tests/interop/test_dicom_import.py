"""DICOM cines into video-only recordings: pydicom's shipped example and cines made here."""

import re
from pathlib import Path

import numpy as np
import pydicom
import pytest
from pydicom import examples
from pydicom.dataset import Dataset, FileMetaDataset
from pydicom.uid import ExplicitVRLittleEndian, generate_uid

from usdemo.cli import main
from usdemo.interop import InteropError
from usdemo.interop.dicom_import import import_dicom
from usdemo.jobs import run_to_end
from usdemo.recording import Recording

IDENTIFYING = ("PatientName", "PatientID", "PatientBirthDate", "StudyDate", "InstitutionName", "StudyInstanceUID")


def _all_text(rec) -> str:
    parts = [f"{k}={v}" for k, v in rec.attrs.items()]
    for name in rec.streams:
        parts += [f"{k}={v}" for k, v in rec.stream(name).attrs.items()]
    parts += [e.detail for e in rec.events]
    return "\n".join(parts)


def test_pydicom_example_cine_imports_as_rgb_without_identifiers(tmp_path, capsys):
    src = examples.get_path("ybr_color")
    ds = pydicom.dcmread(src)
    out = tmp_path / "cine.h5"
    assert main(["import", "dicom", str(src), str(out), "--subject", "S11"]) == 0
    captured = capsys.readouterr()
    assert "no patient name, ID, date or institution is copied" in captured.out and not captured.err
    assert "30 frames 320x240" in captured.out and "Burned In Annotation is NOT STATED" in captured.out
    with Recording.open(out) as rec:
        assert rec.streams == ["video"] and rec.subject == "S11" and rec.n_frames == 30
        assert np.array_equal(rec.stream("video").t_ns, np.rint(np.arange(30) * 33.333e6).astype(np.int64))
        frame = rec.frame(10).astype(float)
        # An ultrasound B-mode picture is gray: decoded YCbCr would leave Cb, Cr near 128 instead.
        tissue = frame.mean(axis=2) > 40
        assert np.abs(frame[tissue] - frame[tissue].mean(axis=1, keepdims=True)).mean() < 6
        text = _all_text(rec)
        for key in IDENTIFYING:
            assert key not in text
            value = str(ds.get(key, "") or "")
            if len(value) >= 3:
                # as a whole value: a short ID such as "204" may sit inside a timestamp by chance
                assert not re.search(rf"(?<![0-9A-Za-z]){re.escape(value)}(?![0-9A-Za-z])", text), key
        assert rec.stream("video").attrs["PhotometricInterpretation"] == "YBR_FULL_422"
        assert any(e.kind == "warning" and e.detail.startswith("Burned In Annotation") for e in rec.events)
        fs = rec.frame_samples()
        assert not fs.valid.any() and np.isnan(fs.quat).all()


def _cine(path, photometric: str, frames: np.ndarray, **timing) -> str:
    meta = FileMetaDataset()
    meta.MediaStorageSOPClassUID = "1.2.840.10008.5.1.4.1.1.3.1"
    meta.MediaStorageSOPInstanceUID = generate_uid()
    meta.TransferSyntaxUID = ExplicitVRLittleEndian
    ds = Dataset()
    ds.file_meta = meta
    ds.SOPClassUID = meta.MediaStorageSOPClassUID
    ds.SOPInstanceUID = meta.MediaStorageSOPInstanceUID
    ds.Modality = "US"
    ds.PatientName = "Doe^Jane"
    ds.PatientID = "MRN-123456"
    n, rows, cols = frames.shape[:3]
    ds.NumberOfFrames, ds.Rows, ds.Columns = n, rows, cols
    ds.SamplesPerPixel = 1 if frames.ndim == 3 else 3
    if ds.SamplesPerPixel == 3:
        ds.PlanarConfiguration = 0
    ds.PhotometricInterpretation = photometric
    ds.BitsAllocated = ds.BitsStored = 8
    ds.HighBit = 7
    ds.PixelRepresentation = 0
    for key, value in timing.items():
        setattr(ds, key, value)
    ds.PixelData = np.ascontiguousarray(frames).tobytes()
    ds.save_as(path, enforce_file_format=True)
    return str(path)


def test_monochrome_cine_with_frame_time_vector(tmp_path):
    frames = np.random.default_rng(1).integers(0, 256, (4, 8, 10), dtype=np.uint8)
    src = _cine(tmp_path / "mono.dcm", "MONOCHROME2", frames, FrameTimeVector=[0, 40, 50, 60])
    out = tmp_path / "mono.h5"
    result = run_to_end(import_dicom(src, out, subject="S12"))
    assert result.frame_time_source == "Frame Time Vector"
    with Recording.open(out) as rec:
        assert np.array_equal(rec.stream("video").t_ns, [0, 40_000_000, 90_000_000, 150_000_000])
        assert np.array_equal(rec.frames(range(4)), np.repeat(frames[..., None], 3, axis=3))
        assert "Doe" not in _all_text(rec) and "MRN-123456" not in _all_text(rec)


def test_ybr_full_cine_with_cine_rate_becomes_rgb(tmp_path):
    rgb = np.random.default_rng(2).integers(0, 256, (3, 6, 8, 3), dtype=np.uint8)
    from pydicom.pixels import convert_color_space

    ybr = convert_color_space(rgb, "RGB", "YBR_FULL")
    src = _cine(tmp_path / "ybr.dcm", "YBR_FULL", ybr, CineRate=25)
    out = tmp_path / "ybr.h5"
    run_to_end(import_dicom(src, out, subject="S13"))
    with Recording.open(out) as rec:
        assert np.array_equal(rec.stream("video").t_ns, [0, 40_000_000, 80_000_000])
        assert np.abs(rec.frames(range(3)).astype(int) - rgb).max() <= 2  # YCbCr round-off


def test_untimed_cine_needs_fps_and_subject_is_required(tmp_path, capsys):
    rgb = np.zeros((2, 4, 4, 3), np.uint8)
    src = _cine(tmp_path / "rgb.dcm", "RGB", rgb)
    with pytest.raises(InteropError, match="give --fps"):
        run_to_end(import_dicom(src, tmp_path / "a.h5", subject="S1"))
    assert not (tmp_path / "a.h5").exists()
    assert main(["import", "dicom", src, str(tmp_path / "b.h5"), "--subject", "S1", "--fps", "10"]) == 0
    with Recording.open(tmp_path / "b.h5") as rec:
        assert rec.stream("video").t_ns[1] == 100_000_000
    with pytest.raises(SystemExit, match="^2$"):  # argparse's exit status for a usage error
        main(["import", "dicom", src, str(tmp_path / "c.h5")])
    assert "--subject" in capsys.readouterr().err
    assert main(["import", "dicom", str(tmp_path / "nothing.dcm"), str(tmp_path / "d.h5"), "--subject", "S1"]) == 2
    assert "no such file" in capsys.readouterr().err


def test_missing_jpeg_decoder_names_the_package(tmp_path, monkeypatch):
    from pydicom.pixels.decoders.base import Decoder

    monkeypatch.setattr(Decoder, "is_available", property(lambda self: False))
    with pytest.raises(InteropError, match=r"JPEG Baseline.*pip install pillow"):
        run_to_end(import_dicom(examples.get_path("ybr_color"), tmp_path / "x.h5", subject="S1"))
    assert not (tmp_path / "x.h5").exists()


def _h5_strings(path) -> list[str]:
    """Every name, attribute and string dataset of an HDF5 file, as text."""
    import h5py

    found: list[str] = []

    def text(value) -> None:
        for item in np.atleast_1d(np.asarray(value, dtype=object)).ravel():
            found.append(item.decode("utf-8", "replace") if isinstance(item, bytes) else str(item))

    def visit(name, obj) -> None:
        found.append(name)
        for key, value in obj.attrs.items():
            found.append(key)
            text(value)
        if isinstance(obj, h5py.Dataset) and obj.dtype.kind in "SUO":
            text(obj[()])

    with h5py.File(path, "r") as f:
        for key, value in f.attrs.items():
            found.append(key)
            text(value)
        f.visititems(visit)
    return found


def test_no_part_of_the_source_path_or_header_identifiers_reaches_the_recording(tmp_path, capsys):
    """A PACS export named by the patient: nothing of its path or identifying header reaches the .h5."""
    import hashlib

    folder = tmp_path / "MRN-X123" / "1.2.826.0.1.3680043.8.498.777"
    folder.mkdir(parents=True)
    frames = np.random.default_rng(5).integers(0, 256, (3, 8, 10), dtype=np.uint8)
    src = _cine(folder / "Doe^Jane_X123_19700101.dcm", "MONOCHROME2", frames, FrameTime=40)
    ds = pydicom.dcmread(src)
    ds.PatientName, ds.PatientID, ds.PatientBirthDate = "Doe^Jane", "X123", "19700101"
    ds.StudyDate, ds.StudyTime, ds.AccessionNumber = "20240229", "101112", "ACC98765"
    ds.InstitutionName, ds.ReferringPhysicianName = "Mercy General", "House^Gregory"
    ds.StudyInstanceUID, ds.SeriesInstanceUID = generate_uid(), generate_uid()
    ds.save_as(src, enforce_file_format=True)
    out = tmp_path / "cine.h5"
    assert main(["import", "dicom", src, str(out), "--subject", "S21"]) == 0
    capsys.readouterr()
    needles = {"Doe", "Jane", "X123", "19700101", "Doe^Jane_X123_19700101", "MRN-X123",
               "1.2.826.0.1.3680043.8.498.777", ".dcm", str(tmp_path)}
    for key in ("PatientName", "PatientID", "PatientBirthDate", "StudyDate", "AccessionNumber", "InstitutionName",
                "ReferringPhysicianName", "StudyInstanceUID", "SeriesInstanceUID", "SOPInstanceUID"):
        needles.add(str(ds.get(key)))
        needles.update(p for p in re.split(r"[\^ ]", str(ds.get(key))) if len(p) >= 3)
    needles.add(str(ds.file_meta.MediaStorageSOPInstanceUID))
    strings = _h5_strings(out)
    raw = out.read_bytes()
    for needle in sorted(needles):
        assert not any(needle in s for s in strings), needle
        assert needle.encode() not in raw, needle
    sha = hashlib.sha256((folder / "Doe^Jane_X123_19700101.dcm").read_bytes()).hexdigest()
    with Recording.open(out) as rec:
        assert sha in rec.stream("video").attrs["source"] and sha in rec.attrs["imported_from"]
        assert any(e.kind == "import" and sha in e.detail for e in rec.events)


def test_every_import_error_is_one_line_without_pydicoms_advice(tmp_path, capsys):
    rgb = np.zeros((2, 4, 4, 3), np.uint8)
    good = _cine(tmp_path / "rgb.dcm", "RGB", rgb, CineRate=10)
    garbage = tmp_path / "garbage.dcm"
    garbage.write_bytes(b"not a dicom file at all" * 20)
    short = tmp_path / "short.dcm"
    ds = pydicom.dcmread(good)
    ds.NumberOfFrames = 3  # says three, holds two
    ds.save_as(short, enforce_file_format=True)
    cases = [([str(garbage), str(tmp_path / "a.h5"), "--subject", "S1"], "not a DICOM file"),
             ([good, str(tmp_path / "b.h5"), "--subject", ""], "a subject pseudonym is required"),
             ([good, str(tmp_path / "c.h5"), "--subject", "  "], "a subject pseudonym is required"),
             ([str(short), str(tmp_path / "d.h5"), "--subject", "S1"], "short.dcm: ")]
    for argv, want in cases:
        assert main(["import", "dicom", *argv]) == 2, argv
        captured = capsys.readouterr()
        assert captured.err.count("\n") == 1 and want in captured.err, captured.err
        assert "force" not in captured.err.lower() and "stored as" not in captured.err
        assert not Path(argv[1]).exists()
