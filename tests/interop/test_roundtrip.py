"""Recording -> MCAP -> import bag gives the same samples; recording -> PLUS -> parsed back gives the same poses and times."""

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from usdemo.cli import main
from usdemo.interop import InteropError
from usdemo.interop.bag_import import import_bag
from usdemo.interop.mcap_export import export_mcap
from usdemo.interop.plus_export import export_plus, read_sequence
from usdemo.jobs import run_to_end
from usdemo.recording import Recording


def _first_sample_ns(streams):
    return min(int(s["t_ns"].min()) for s in streams.values())


@pytest.mark.parametrize("images", ["png", "raw"])
def test_mcap_round_trip_gives_the_same_samples(recording, streams, tmp_path, images):
    mcap = tmp_path / "scan.mcap"
    run_to_end(export_mcap(recording, mcap, images=images))
    topic = "/usdemo/image" if images == "raw" else "/usdemo/image/compressed"
    back = tmp_path / "back.h5"
    run_to_end(import_bag(mcap, back, video_topic=topic, imu_topic="/usdemo/imu", ft_topic="/usdemo/wrench", subject="S07"))
    shift = _first_sample_ns(streams)  # the imported clock starts at the first sample
    with Recording.open(recording) as rec, Recording.open(back) as got:
        assert got.t0_utc_ns == rec.t0_utc_ns + shift
        for name in ("video", "imu", "ft"):
            assert np.array_equal(got.stream(name).t_ns, rec.stream(name).t_ns - shift), name
            assert np.array_equal(got.stream(name).recv_ns, got.stream(name).t_ns)
        assert np.array_equal(got.frames(range(got.n_frames)), rec.frames(range(rec.n_frames)))
        assert np.array_equal(got.stream("imu").values(), rec.stream("imu").values())
        assert np.array_equal(got.stream("ft").values(), rec.stream("ft").values())
        assert not [e for e in got.events if e.kind == "time_fallback"]


def test_mcap_carries_labels_and_metadata(labelled, tmp_path):
    import json

    from mcap.reader import make_reader

    mcap = tmp_path / "scan.mcap"
    assert main(["export", "mcap", str(labelled), str(mcap), "--images", "jpeg"]) == 0
    with open(mcap, "rb") as fh:
        reader = make_reader(fh)
        meta = {m.name: m.metadata for m in reader.iter_metadata()}
        rows = [msg for _, _, msg in reader.iter_messages(topics=["/usdemo/labels"])]
    assert meta["usdemo"]["subject"] == "S07"
    assert len(rows) == 30
    from rosbags.typesys import Stores, get_typestore

    text = get_typestore(Stores.ROS2_HUMBLE).deserialize_cdr(rows[4].data, "std_msgs/msg/String").data
    assert json.loads(text) == {"frame": 4, "merged": None, "annotators": {"ann": 1}}


def test_mcap_stores_no_part_of_the_recordings_file_name_or_path(recording, tmp_path):
    """A file (and its folder) named after the patient must not travel into the export."""
    import shutil

    from mcap.reader import make_reader

    folder = tmp_path / "Smith_John_MRN4417"
    folder.mkdir()
    named = folder / "Doe^Jane_X123_19700101.h5"
    shutil.copy(recording, named)
    out = tmp_path / "export.mcap"
    run_to_end(export_mcap(named, out))
    data = out.read_bytes()
    parts = ["Smith_John_MRN4417", "Smith", "MRN4417", "Doe^Jane_X123_19700101", "Doe^Jane", "X123", "19700101",
             str(named), str(folder)]
    assert [p for p in parts if p.encode() in data] == []
    with open(out, "rb") as fh:
        meta = {m.name: m.metadata for m in make_reader(fh).iter_metadata()}
    with Recording.open(named) as rec:
        assert meta["usdemo"]["session_id"] == str(rec.session_id) != ""
    assert "recording" not in meta["usdemo"]


@pytest.mark.parametrize("name, kw", [("scan.igs.mha", {}), ("scan.igs.nrrd", {"compress": True}),
                                      ("packed.igs.mha", {"compress": True})])
def test_plus_round_trip_gives_the_same_poses_and_times(recording, tmp_path, name, kw):
    out = tmp_path / name
    run_to_end(export_plus(recording, out, **kw))
    seq = read_sequence(out)
    with Recording.open(recording) as rec:
        fs = rec.frame_samples()
        assert np.array_equal(np.rint(seq.timestamps() * 1e9).astype(np.int64), fs.t_ns)
        status = np.array([f["ProbeToReferenceTransformStatus"] == "OK" for f in seq.frame_fields])
        assert np.array_equal(status, fs.pose_valid)
        m = seq.transforms()
        want = Rotation.from_quat(fs.quat, scalar_first=True).as_matrix()
        ok = fs.pose_valid
        assert np.allclose(m[ok, :3, :3], want[ok], atol=1e-8) and np.all(m[:, :3, 3] == 0) and np.all(m[:, 3] == [0, 0, 0, 1])
        assert np.array_equal(m[~ok], np.broadcast_to(np.eye(4), m[~ok].shape))  # INVALID carries identity
        wrench = np.array([[float(v) for v in f["ProbeWrench"].split()] for f in seq.frame_fields])
        assert np.allclose(wrench[fs.force_valid], fs.wrench[fs.force_valid], rtol=1e-8)
        assert np.array_equal(seq.frames, rec.frames(range(rec.n_frames)))
    if name == "packed.igs.mha":
        raw = out.read_bytes()
        body = len(raw) - raw.index(b"ElementDataFile = LOCAL\n") - len(b"ElementDataFile = LOCAL\n")
        assert seq.header["CompressedData"] == "True" and int(seq.header["CompressedDataSize"]) == body
    elif name.endswith(".mha"):
        lines = out.read_bytes().split(b"ElementDataFile = LOCAL\n")[0].decode().splitlines()
        assert lines[:2] == ["ObjectType = Image", "NDims = 3"]
        assert "DimSize = 32 24 30" in lines and "UltrasoundImageOrientation = MF" in lines
        assert "Seq_Frame0000_ImageStatus = OK" in lines and "ElementType = MET_UCHAR" in lines
    else:
        assert seq.header["kinds"] == "vector domain domain list" and seq.header["encoding"] == "gzip"


def test_plus_gray_and_refusals(recording, tmp_path, capsys):
    out = tmp_path / "gray.igs.mha"
    assert main(["export", "plus", str(recording), str(out), "--gray"]) == 0
    seq = read_sequence(out)
    assert seq.frames.shape == (30, 24, 32, 1) and seq.header["UltrasoundImageType"] == "BRIGHTNESS"
    assert main(["export", "plus", str(recording), str(out)]) == 2
    assert "exists" in capsys.readouterr().err
    with pytest.raises(InteropError, match=r"\.igs\.mha"):
        run_to_end(export_plus(recording, tmp_path / "x.png"))


def test_video_only_recording_exports_without_pose_fields(video_only, tmp_path):
    out = tmp_path / "cine.igs.mha"
    run_to_end(export_plus(video_only, out))
    seq = read_sequence(out)
    assert "ProbeToReferenceTransform" not in seq.frame_fields[0] and "Timestamp" in seq.frame_fields[0]


def test_a_stopped_export_leaves_nothing(recording, tmp_path):
    records = list(export_mcap(recording, tmp_path / "scan.mcap", stop=lambda: True))
    assert records[-1].kind == "stopped"
    assert not list(tmp_path.iterdir())


def test_mcap_registers_only_used_schemas_and_publishes_the_orientation_on_tf(recording, video_only, tmp_path):
    from mcap.reader import make_reader
    from rosbags.typesys import Stores, get_typestore

    store = get_typestore(Stores.ROS2_HUMBLE)
    for source, images in ((recording, "png"), (video_only, "raw")):
        out = tmp_path / f"{source.stem}.mcap"
        run_to_end(export_mcap(source, out, images=images))
        with open(out, "rb") as fh:
            reader = make_reader(fh)
            summary = reader.get_summary()
            used = {c.schema_id for c in summary.channels.values()}
            assert set(summary.schemas) == used, {s.name for s in summary.schemas.values()}
            tf = [(m, schema.name) for schema, channel, m in reader.iter_messages(topics=["/tf"])]
        if source == video_only:
            assert not tf and {s.name for s in summary.schemas.values()} == {"sensor_msgs/msg/Image", "std_msgs/msg/String"}
            continue
        assert tf and tf[0][1] == "tf2_msgs/msg/TFMessage"
        with Recording.open(recording) as rec:
            imu = rec.stream("imu")
            assert len(tf) == len(imu.t_ns)
            first = store.deserialize_cdr(tf[0][0].data, "tf2_msgs/msg/TFMessage").transforms[0]
            q = first.transform.rotation
            assert first.header.frame_id == "world" and first.child_frame_id == "probe"
            assert np.allclose([q.w, q.x, q.y, q.z], imu.values()[0]) and tf[0][0].log_time == rec.t0_utc_ns + imu.t_ns[0]
