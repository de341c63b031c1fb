"""PLUS sequence files read as PLUS defines them: the image orientation, the frame status, the header fields."""

import gzip
from pathlib import Path

import numpy as np
import pytest
from interop_data import FRAME_SHAPE, T0_UTC_NS
from scipy.spatial.transform import Rotation

from usdemo.cli import main
from usdemo.interop.plus_export import export_plus, read_sequence
from usdemo.jobs import run_to_end
from usdemo.recording import RecordingWriter

DOCS = Path(__file__).resolve().parents[2] / "docs" / "interop.md"


def to_mf(frames: np.ndarray, orientation: str) -> np.ndarray:
    """Frames (N, rows, cols, C) as PLUS brings them to MF: its definition of the two letters.

    First letter: the probe's marked side lies toward +x (M) or -x (U, so flip x); second:
    the far side (away from the probe) lies toward +y (F) or -y (N, so flip y).
    """
    if orientation[0] == "U":
        frames = frames[:, :, ::-1]
    if orientation[1] == "N":
        frames = frames[:, ::-1]
    return frames


def _write(path, video_t, imu_t=None, marker_col=None):
    rows, cols = FRAME_SHAPE
    frames = np.zeros((len(video_t), rows, cols, 3), np.uint8)
    if marker_col is not None:
        frames[:, :3, marker_col:marker_col + 3] = 255  # the scanner's orientation mark, at the top
    specs = {"video": {"nominal_rate_hz": 30.0}}
    if imu_t is not None:
        specs["imu"] = {"nominal_rate_hz": 100.0}
    with RecordingWriter(path, subject="S07", frame_shape=FRAME_SHAPE, streams=specs, t0_utc_ns=T0_UTC_NS) as w:
        w.append("video", frames, np.asarray(video_t, np.int64))
        if imu_t is not None:
            t = np.asarray(imu_t, np.int64)
            q = Rotation.from_rotvec(np.c_[0.4 + 0 * t, 0.2 + 1e-9 * t, 0 * t]).as_quat(scalar_first=True)
            w.append("imu", q.astype(np.float32), t)
    return path


@pytest.mark.parametrize("marker, col", [("right", FRAME_SHAPE[1] - 3), ("left", 0)])
def test_orientation_header_puts_the_marked_side_where_plus_says(tmp_path, marker, col):
    rec = _write(tmp_path / "scan.h5", np.arange(3) * 33_000_000, marker_col=col)
    out = tmp_path / "scan.igs.mha"
    assert main(["export", "plus", str(rec), str(out), "--marker", marker]) == 0
    seq = read_sequence(out)
    orientation = seq.header["UltrasoundImageOrientation"]
    assert orientation == {"right": "MF", "left": "UF"}[marker]
    mf = to_mf(seq.frames, orientation)
    bright = np.argwhere(mf[0, :, :, 0] == 255)
    # In MF the mark sits on the right of the picture, at the top (the probe's side).
    assert bright[:, 1].min() >= FRAME_SHAPE[1] // 2 and bright[:, 0].max() < FRAME_SHAPE[0] // 2
    text = DOCS.read_text(encoding="utf-8")
    assert "marked side of the probe is on the right of the picture" in text
    assert "if the marker was on the right of\nthe picture, flip" not in text


def test_invalid_frames_carry_identity_and_the_status_follows_the_documented_rule(tmp_path):
    ms = 1_000_000
    video_t = np.arange(30) * 33 * ms                      # 0 .. 957 ms
    imu_t = np.r_[np.arange(10, 400, 10), np.arange(700, 950, 10)] * ms  # starts at 10 ms, a 0.3 s gap, ends at 940 ms
    rec = _write(tmp_path / "scan.h5", video_t, imu_t)
    out = tmp_path / "scan.igs.nrrd"
    run_to_end(export_plus(rec, out, compress=True))
    seq = read_sequence(out)
    status = np.array([f["ProbeToReferenceTransformStatus"] for f in seq.frame_fields])
    # The rule of docs/interop.md: OK where the frame lies between two pose samples at most 0.1 s apart.
    after = np.searchsorted(imu_t, video_t)
    inside = (after > 0) & (after < len(imu_t))
    span = np.where(inside, imu_t[np.minimum(after, len(imu_t) - 1)] - imu_t[np.maximum(after - 1, 0)], 0)
    on_sample = np.isin(video_t, imu_t)
    want_ok = (inside & (span <= 100 * ms)) | on_sample
    assert np.array_equal(status == "OK", want_ok)
    assert status[0] == "INVALID" and status[-1] == "INVALID" and (status == "INVALID").sum() > 5
    m = seq.transforms()
    assert np.array_equal(m[status == "INVALID"], np.broadcast_to(np.eye(4), m[status == "INVALID"].shape))
    assert not np.allclose(m[status == "OK"][:, :3, :3], np.eye(3))
    assert "at most 0.1 s apart" in DOCS.read_text(encoding="utf-8")


def test_headers_name_kinds_and_no_temporary_file(recording, tmp_path):
    mha = tmp_path / "scan.igs.mha"
    run_to_end(export_plus(recording, mha))
    assert read_sequence(mha).header["Kinds"] == "domain domain list"
    nrrd = tmp_path / "scan.igs.nrrd"
    run_to_end(export_plus(recording, nrrd, compress=True))
    raw = nrrd.read_bytes()
    body = raw[raw.index(b"\n\n") + 2:]
    assert body[:2] == b"\x1f\x8b" and not body[3] & 0x08  # no FNAME in the gzip member header
    assert b".part" not in raw and gzip.decompress(body)
