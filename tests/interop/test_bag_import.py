"""ROS bags written by rosbags' own writers, imported as recordings."""

import numpy as np
import pytest
from rosbags.typesys import Stores, get_typestore

from bags import BASE_NS, compressed_msg, image_msg, imu_msg, wrench, wrench_stamped_msg, write_bag
from usdemo.cli import main
from usdemo.interop import InteropError, ros_messages as rm
from usdemo.interop.bag_import import import_bag, list_topics
from usdemo.jobs import run_to_end
from usdemo.recording import Recording

IMG, IMU, WS, W, CI = ("sensor_msgs/msg/Image", "sensor_msgs/msg/Imu", "geometry_msgs/msg/WrenchStamped",
                       "geometry_msgs/msg/Wrench", "sensor_msgs/msg/CompressedImage")
T1 = get_typestore(Stores.ROS1_NOETIC).types
T2 = get_typestore(Stores.ROS2_HUMBLE).types
RECV_DELAY = 2_000_000


def _rgb(i, h=12, w=16):
    rng = np.random.default_rng(i)
    return rng.integers(0, 256, (h, w, 3), dtype=np.uint8)


def _smooth(i, h=32, w=48):
    y, x = np.mgrid[0:h, 0:w]
    return np.stack([x * 5, y * 7, (x + y + 10 * i) * 2], axis=2).clip(0, 255).astype(np.uint8)


def _ros1_messages():
    """10 frames at 30 Hz, 20 IMU at 60 Hz (seq 5 and 6 missing, stamp 3 zero), 30 wrenches at 90 Hz (one stamp back)."""
    msgs = []
    for i in range(10):
        ns = BASE_NS + int(i * 1e9 / 30)
        msgs.append(("/us/image", IMG, ns + RECV_DELAY, image_msg(T1, True, ns, i, _rgb(i), "rgb8")))
    seqs = [s for s in range(22) if s not in (5, 6)]
    for k, seq in enumerate(seqs):
        ns = BASE_NS + int(k * 1e9 / 60)
        q = np.array([np.cos(0.01 * k), np.sin(0.01 * k), 0.0, 0.0])
        msgs.append(("/imu", IMU, ns + RECV_DELAY, imu_msg(T1, True, 0 if k == 3 else ns, seq, q)))
    for k in range(30):
        ns = BASE_NS + int(k * 1e9 / 90)
        stamp = ns - 30_000_000 if k == 10 else ns  # goes back behind wrench 9
        msgs.append(("/ft", WS, ns + RECV_DELAY, wrench_stamped_msg(T1, True, stamp, k, [k, 0, 1, 0, 0, 0.5])))
    return sorted(msgs, key=lambda m: m[2])


@pytest.fixture(scope="module")
def ros1_bag(tmp_path_factory):
    return write_bag(tmp_path_factory.mktemp("bag1") / "scan.bag", True, _ros1_messages())


def test_ros1_bag_imports_with_stamps_fallbacks_and_counters(ros1_bag, tmp_path):
    out = tmp_path / "scan.h5"
    result = run_to_end(import_bag(ros1_bag, out, video_topic="/us/image", imu_topic="/imu", ft_topic="/ft", subject="S03"))
    assert result.samples == {"video": 10, "imu": 20, "ft": 30}
    with Recording.open(out) as rec:
        assert rec.subject == "S03" and rec.t0_utc_ns == BASE_NS
        video = rec.stream("video")
        assert np.array_equal(video.t_ns, [int(i * 1e9 / 30) for i in range(10)])
        assert np.array_equal(video.recv_ns, video.t_ns + RECV_DELAY)
        assert np.array_equal(rec.frames(range(10)), np.stack([_rgb(i) for i in range(10)]))
        imu = rec.stream("imu")
        want = np.array([int(k * 1e9 / 60) for k in range(20)])
        want[3] += RECV_DELAY  # zero stamp: the receive time is used
        assert np.array_equal(imu.t_ns, want)
        assert np.allclose(imu.values()[:, 1], np.sin(0.01 * np.arange(20)), atol=1e-6)
        ft = rec.stream("ft")
        assert ft.t_ns[10] == int(10 * 1e9 / 90) + RECV_DELAY  # stamp went back: receive time
        counters = rec.counters
        assert counters["imu"]["dropped"] == 2 and counters["imu"]["received"] == 20
        assert counters["ft"]["reordered"] == 1
        fallbacks = [e for e in rec.events if e.kind == "time_fallback"]
        assert {e.detail.split(":")[0] for e in fallbacks} == {"imu", "ft"}
        assert any(e.kind == "import" and "ROS 1 bag" in e.detail for e in rec.events)
        fs = rec.frame_samples()
        assert fs.valid[1:].all()


def test_list_shows_topics_types_counts_and_rates(ros1_bag, capsys):
    rows = {r.topic: r for r in list_topics(ros1_bag)}
    assert rows["/imu"].msgtype == IMU and rows["/imu"].count == 20
    assert rows["/us/image"].rate_hz == pytest.approx(30, rel=1e-3)
    assert main(["import", "bag", str(ros1_bag), "--list"]) == 0
    text = capsys.readouterr().out
    assert "/ft" in text and "geometry_msgs/msg/WrenchStamped" in text and "--ft-topic" in text


def test_ros2_sqlite_bag_with_jpeg_png_and_unstamped_wrench(tmp_path):
    msgs = []
    for i in range(6):
        ns = BASE_NS + i * 40_000_000
        msgs.append(("/cam/compressed", CI, ns + 1000, compressed_msg(T2, False, ns, i, _rgb(i, 32, 48) if i % 2 else _smooth(i), "png" if i % 2 else "jpeg")))
    for k in range(8):
        msgs.append(("/wrench", W, BASE_NS + k * 30_000_000, wrench(T2, [0, 0, k, 0, 0, 0])))
    bag = write_bag(tmp_path / "bag2", False, sorted(msgs, key=lambda m: m[2]))
    out = tmp_path / "scan.h5"
    assert main(["import", "bag", str(bag), str(out), "--video-topic", "/cam/compressed", "--ft-topic", "/wrench",
                 "--subject", "S04"]) == 0
    with Recording.open(out) as rec:
        assert rec.streams == ["video", "ft"]
        frames = rec.frames(range(6))
        assert np.array_equal(frames[1], _rgb(1, 32, 48))  # png: lossless
        assert np.abs(frames[0].astype(int) - _smooth(0)).mean() < 3  # jpeg: close
        assert np.array_equal(rec.stream("ft").t_ns, np.arange(8) * 30_000_000)  # no header: receive time
        assert any(e.kind == "time_fallback" and e.detail.startswith("ft: 8 of 8") for e in rec.events)


def test_ros2_mcap_bag_folder_imports(tmp_path):
    msgs = [("/img", IMG, BASE_NS + i * 50_000_000, image_msg(T2, False, BASE_NS + i * 50_000_000, i, _rgb(i), "bgr8")) for i in range(3)]
    bag = write_bag(tmp_path / "bag_mcap", False, msgs, storage="mcap")
    out = tmp_path / "scan.h5"
    run_to_end(import_bag(bag, out, video_topic="/img", subject="S05"))
    with Recording.open(out) as rec:
        assert np.array_equal(rec.frame(2), _rgb(2)[:, :, ::-1])


def test_refused_orientation_leaves_no_file(tmp_path):
    msgs = [("/img", IMG, BASE_NS, image_msg(T2, False, BASE_NS, 0, _rgb(0), "rgb8")),
            ("/imu", IMU, BASE_NS + 1, imu_msg(T2, False, BASE_NS + 1, 0, [1, 0, 0, 0], cov0=-1.0))]
    bag = write_bag(tmp_path / "bag", False, msgs)
    out = tmp_path / "scan.h5"
    with pytest.raises(InteropError, match=r"/imu: message 0 .*orientation_covariance\[0\] = -1"):
        run_to_end(import_bag(bag, out, video_topic="/img", imu_topic="/imu", subject="S01"))
    assert not out.exists() and not list(tmp_path.glob(".*part"))


def test_bad_topics_and_existing_output_are_one_line_errors(ros1_bag, tmp_path, capsys):
    assert main(["import", "bag", str(ros1_bag), str(tmp_path / "a.h5"), "--video-topic", "/imu", "--subject", "S1"]) == 2
    assert "carries sensor_msgs/msg/Imu" in capsys.readouterr().err
    assert main(["import", "bag", str(ros1_bag), str(tmp_path / "a.h5"), "--video-topic", "/nope", "--subject", "S1"]) == 2
    assert "has no topic '/nope'" in capsys.readouterr().err
    assert main(["import", "bag", str(ros1_bag), str(tmp_path / "a.h5")]) == 2
    assert "needs --video-topic, --subject" in capsys.readouterr().err
    (tmp_path / "taken.h5").write_bytes(b"keep")
    assert main(["import", "bag", str(ros1_bag), str(tmp_path / "taken.h5"), "--video-topic", "/us/image", "--subject", "S1"]) == 2
    assert "never overwritten" in capsys.readouterr().err and (tmp_path / "taken.h5").read_bytes() == b"keep"
    assert main(["import", "bag", str(tmp_path / "missing.bag"), "--list"]) == 2
    assert "no such bag" in capsys.readouterr().err


RED = np.zeros((4, 6, 3), np.uint8)
RED[..., 0] = 200


def _bayer(pattern: str, rgb):
    """The mosaic a camera with colour filters ``pattern`` (e.g. "rggb", row-major 2x2) records."""
    mosaic = np.zeros(rgb.shape[:2], np.uint8)
    for k, colour in enumerate(pattern):
        dy, dx = divmod(k, 2)
        mosaic[dy::2, dx::2] = rgb[dy::2, dx::2, "rgb".index(colour)]
    return mosaic


@pytest.mark.parametrize("encoding, pixels, want, kw", [
    ("rgb8", _rgb(1, 4, 6), _rgb(1, 4, 6), {"pad": 3}),
    ("bgr8", _rgb(1, 4, 6)[:, :, ::-1], _rgb(1, 4, 6), {}),
    ("mono8", _rgb(1, 4, 6)[:, :, 0], np.repeat(_rgb(1, 4, 6)[:, :, :1], 3, axis=2), {}),
    ("mono16", (_rgb(1, 4, 6)[:, :, 0].astype("<u2") * 256), np.repeat(_rgb(1, 4, 6)[:, :, :1], 3, axis=2), {"scale16": 1 / 256}),
    ("16UC1", (_rgb(1, 4, 6)[:, :, 0].astype(np.uint16) * 256).astype(">u2"), np.repeat(_rgb(1, 4, 6)[:, :, :1], 3, axis=2), {"scale16": 1 / 256, "bigendian": True}),
    *[(f"bayer_{p}8", _bayer(p, RED), RED, {}) for p in ("rggb", "bggr", "gbrg", "grbg")],
])
def test_image_encodings(encoding, pixels, want, kw):
    scale16 = kw.pop("scale16", 1.0)
    msg = image_msg(T1, True, BASE_NS, 0, np.ascontiguousarray(pixels), encoding, **kw)
    got = rm.image_to_rgb(msg, "/img", scale16)
    assert got.shape == want.shape and got.dtype == np.uint8
    assert np.array_equal(got, want)


def test_unknown_encoding_and_zero_orientation_are_named():
    msg = image_msg(T1, True, BASE_NS, 0, _rgb(0, 4, 6)[:, :, :2].copy(), "yuv422")
    with pytest.raises(InteropError, match="'yuv422' is not supported"):
        rm.image_to_rgb(msg, "/img")
    with pytest.raises(InteropError, match="all-zero orientation"):
        rm.imu_orientation(imu_msg(T1, True, BASE_NS, 0, [0, 0, 0, 0]), "/imu", 4)


def test_a_stopped_import_leaves_nothing(ros1_bag, tmp_path):
    from usdemo.jobs import StopFlag

    stop = StopFlag()
    out = tmp_path / "scan.h5"
    job = import_bag(ros1_bag, out, video_topic="/us/image", imu_topic="/imu", ft_topic="/ft", subject="S03", stop=stop)
    records = []
    for record in job:
        records.append(record)
        if record.kind == "prepare":
            continue
        stop.set("user pressed stop")
    assert records[-1].kind == "stopped" and "was not written" in records[-1].message
    assert not out.exists() and not [p for p in tmp_path.iterdir()]


def test_no_time_is_before_zero_when_an_imu_sample_is_stamped_before_anything_arrived(tmp_path):
    ms = 1_000_000
    msgs = [("/img", IMG, BASE_NS + i * 33 * ms + RECV_DELAY, image_msg(T2, False, BASE_NS + i * 33 * ms, i, _rgb(i), "rgb8"))
            for i in range(4)]
    q = np.array([1.0, 0.0, 0.0, 0.0])
    # Stamped 3 ms before the first frame's stamp and 5 ms before anything was received.
    msgs += [("/imu", IMU, BASE_NS + k * 10 * ms + 1 * ms, imu_msg(T2, False, BASE_NS + k * 10 * ms - 3 * ms, k, q))
             for k in range(12)]
    bag = write_bag(tmp_path / "early", False, sorted(msgs, key=lambda m: m[2]))
    out = tmp_path / "scan.h5"
    run_to_end(import_bag(bag, out, video_topic="/img", imu_topic="/imu", subject="S06"))
    with Recording.open(out) as rec:
        assert rec.t0_utc_ns == BASE_NS - 3 * ms  # the earliest time used
        for name in ("video", "imu"):
            stream = rec.stream(name)
            assert stream.t_ns.min() >= 0 and stream.recv_ns.min() >= 0, name
        assert rec.stream("imu").t_ns[0] == 0 and rec.stream("video").t_ns[0] == 3 * ms
        assert min(e.t_ns for e in rec.events) >= 0


@pytest.mark.parametrize("ros1", [True, False])
def test_no_part_of_the_bag_path_reaches_the_recording(tmp_path, ros1):
    """A bag (file or ROS 2 folder) named after a patient: the .h5 keeps its SHA-256, never its name."""
    ms = 1_000_000
    types = T1 if ros1 else T2
    msgs = [("/img", IMG, BASE_NS + i * 33 * ms + RECV_DELAY, image_msg(types, ros1, BASE_NS + i * 33 * ms, i, _rgb(i), "rgb8"))
            for i in range(3)]
    folder = tmp_path / "MRN-4417_Smith"
    folder.mkdir()
    bag = write_bag(folder / ("Doe^Jane_X123_19700101" + (".bag" if ros1 else "")), ros1, msgs)
    out = tmp_path / "scan.h5"
    run_to_end(import_bag(bag, out, video_topic="/img", subject="S07"))
    from usdemo.interop.provenance import source_sha256

    raw = out.read_bytes()
    for part in ("Doe", "Jane", "X123", "19700101", "MRN-4417", "4417", "Smith"):
        assert part.encode() not in raw, part
    with Recording.open(out) as rec:
        assert rec.attrs["imported_from"].endswith(source_sha256(bag))
