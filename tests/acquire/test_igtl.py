"""IgtlSource against the IGTL twin and a raw byte server: no frame lost, faults counted."""

from __future__ import annotations

import signal
import socket
import struct
import threading
import time

import numpy as np
import pytest

pyigtl = pytest.importorskip("pyigtl")  # the optional extra usdemo[igtl]

from test_video_standins import StandInDemo, StandInPhantom, decode_ms
from usdemo.acquire.igtl import IgtlSource
from usdemo.errors import ConfigError, DeviceError
from usdemo.sim.devices.faults import Faults
from usdemo.sim.devices.igtl import IgtlTwin, run_twin
from usdemo.sim.devices.scan import SimulatedScan

SIZE = (160, 120)


@pytest.fixture
def scan():
    return SimulatedScan(StandInDemo())


def _twin(scan, **kw):
    kw.setdefault("fps", 60.0)
    kw.setdefault("pose_rate", 100.0)
    kw.setdefault("size", SIZE)
    return IgtlTwin(scan, StandInPhantom(), port=0, **kw)


def _drain(dev, seconds, poll_s=0.05):
    got, deadline = [], time.monotonic() + seconds
    while time.monotonic() < deadline:
        got += dev.read(poll_s)
    return got


def _contiguous(seqs):
    return list(seqs) == list(range(seqs[0], seqs[0] + len(seqs)))


def _all_sent_arrived(twin, stream, samples):
    """Every message the twin sent after the first one received, and nothing else,
    arrived in order (the twin may itself give up frames when the machine is loaded)."""
    seqs = [s.seq for s in samples]
    # the twin notes a message as sent after its send returns, and a loaded machine may run the
    # receiver first: wait until the last one arrived is noted before comparing
    deadline = time.monotonic() + 5.0
    while seqs[-1] not in twin.recent_sent[stream] and time.monotonic() < deadline:
        time.sleep(0.01)
    sent = [i for i in list(twin.recent_sent[stream]) if seqs[0] <= i <= seqs[-1]]
    return seqs == sent

def test_video_and_pose_views_share_one_connection(scan):
    with _twin(scan) as twin:
        src = IgtlSource(port=twin.port)
        video, pose = src.video_device(), src.pose_device()
        vinfo, pinfo = video.open(), pose.open()
        assert vinfo.stream == "video" and vinfo.shape == (120, 160, 3) and vinfo.device_clock == "ns_igtl"
        assert pinfo.stream == "imu" and pinfo.shape == (4,) and pinfo.units == "quaternion wxyz"
        assert vinfo.nominal_rate_hz == pytest.approx(60.0, rel=0.01)
        assert pinfo.nominal_rate_hz == pytest.approx(100.0, rel=0.01)
        video.start()
        pose.start()
        frames, poses = [], []
        deadline = time.monotonic() + 0.8
        while time.monotonic() < deadline:
            frames += video.read(0.02)
            poses += pose.read(0.0)
        src.close()
        assert len(frames) >= 5 and len(poses) >= 5
        assert _all_sent_arrived(twin, "video", frames) and _all_sent_arrived(twin, "pose", poses)
        for s in frames:
            t = twin.true_ns(s)
            assert t == twin.frame_time_ns(s.seq)  # the message ID is the frame index
            assert decode_ms(s.data) == round(scan.scan_time_s(t) * 1000)
            assert s.data.dtype == np.uint8 and s.data.flags.writeable
        true_q = scan.state_at_host(np.array([twin.true_ns(s) for s in poses])).quat_wxyz
        assert np.allclose([s.data for s in poses], true_q, atol=1e-6)
        assert all(s.data[0] >= 0 for s in poses)
        assert np.all(np.diff([s.recv_ns for s in frames]) > 0)
        assert pose.last_matrix.shape == (4, 4) and pose.last_matrix[0, 3] == pytest.approx(
            scan.scan_time_s(twin.true_ns(poses[-1])), abs=0.02)
        assert video.stats.dropped == 0 and pose.stats.dropped == 0 and video.stats.connected is False
        src.close()


def test_slow_poller_loses_no_frame(scan):
    with _twin(scan, fps=60.0) as twin:
        src = IgtlSource(port=twin.port)
        video = src.video_device()
        video.open()
        video.start()
        got = []
        for _ in range(4):  # read only every 0.35 s: pyigtl's own client would keep 1 of ~21
            time.sleep(0.35)
            got += video.read(0.0)
        twin.stop()
        got += _drain(video, 0.2)
        sent = twin.sent["video"]
        video.close()
        seqs = [s.seq for s in got]
        assert len(got) >= 10 and _all_sent_arrived(twin, "video", got)
        assert seqs[-1] == twin.last_sent["video"]  # up to the last frame the twin sent
        assert video.stats.dropped == twin.overruns and video.stats.received == len(got) <= sent


def test_lost_messages_counted_from_message_ids(scan):
    with _twin(scan, faults=Faults(loss_rate=0.2, seed=2)) as twin:
        src = IgtlSource(port=twin.port)
        video = src.video_device()
        video.open()
        video.start()
        got = _drain(video, 0.8)
        video.close()
        seqs = np.array([s.seq for s in got])
        assert np.any(np.diff(seqs) > 1)
        assert video.stats.dropped == int(np.sum(np.diff(seqs) - 1))


def test_header_v1_grey_frames_and_time_gaps(scan):
    with _twin(scan, header_version=1, grayscale=True, faults=Faults(loss_rate=0.2, seed=4)) as twin:
        src = IgtlSource(port=twin.port)
        video = src.video_device()
        assert video.open().extra["header_version"] == 1
        video.start()
        got = _drain(video, 0.8)
        video.close()
        assert [s.seq for s in got] == list(range(len(got)))  # a receive counter
        assert all(np.array_equal(s.data[..., 0], s.data[..., 2]) for s in got)
        k = np.array([round((twin.true_ns(s) - scan.t0_ns) * 60 / 1e9) for s in got])
        assert video.stats.dropped == int(np.sum(np.diff(k) - 1)) > 0


def test_latency_and_clock_model(scan):
    faults = Faults(clock_offset_s=-3.0, drift_ppm=50.0, delay_min_ms=1.0, delay_max_ms=3.0, seed=1)
    with _twin(scan, latency_ms=60.0, faults=faults) as twin:
        src = IgtlSource(port=twin.port)
        video, pose = src.video_device(), src.pose_device()
        video.open()
        pose.open()
        video.start()
        pose.start()
        frames = _drain(video, 0.4)
        poses = pose.read(0.0)
        src.close()
        assert frames and poses
        for s in frames:
            t = twin.true_ns(s)
            assert decode_ms(s.data) == round(scan.scan_time_s(t) * 1000)
            assert s.recv_ns - t >= 61e6  # the latency plus at least the minimum delay
        # the header stamps carry the latency: 60 ms later than the pose at the same instant
        stamp_minus_true = [s.device_t - twin.true_ns(s) for s in frames]
        pose_minus_true = [s.device_t - twin.true_ns(s) for s in poses]
        assert np.median(stamp_minus_true) - np.median(pose_minus_true) == pytest.approx(60e6, abs=1e4)


def test_reconnect_after_the_server_goes_away(scan):
    faults = Faults(disconnect_at_s=0.5, reconnect_after_s=0.3)
    scan = SimulatedScan(StandInDemo(), t0_ns=time.monotonic_ns())
    with _twin(scan, faults=faults) as twin:
        src = IgtlSource(port=twin.port, reconnect_s=0.05)
        video = src.video_device()
        video.open()
        video.start()
        got = _drain(video, 1.3)
        assert video.stats.reconnects == 1 and video.stats.connected
        video.close()
        seqs = np.array([s.seq for s in got])
        assert np.max(np.diff(seqs)) >= 15
        assert video.stats.dropped == int(np.sum(np.diff(seqs) - 1))


def test_wrong_device_name_lists_what_the_server_sends(scan):
    with _twin(scan) as twin:
        src = IgtlSource(port=twin.port, image_device="Image_Reference", first_message_timeout_s=0.5)
        with pytest.raises(DeviceError, match=r"server sends: .*IMAGE 'Image'"):
            src.video_device().open()
        src.close()


def test_no_server_is_a_device_error():
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    src = IgtlSource(port=port, connect_timeout_s=0.3, reconnect_s=0.05)
    with pytest.raises(DeviceError, match="cannot connect .* PlusServer"):
        src.pose_device().open()
    src.close()


def test_bad_arguments():
    with pytest.raises(ConfigError, match="port 70000 is out of range"):
        IgtlSource(port=70000)
    box = {}

    def make():
        try:
            IgtlTwin(SimulatedScan(StandInDemo()), StandInPhantom(), port=0)
        except ConfigError as exc:
            box["err"] = exc

    t = threading.Thread(target=make)
    t.start()
    t.join()
    assert "main thread" in str(box["err"])


def test_twin_restores_signal_handlers(scan):
    before = signal.getsignal(signal.SIGINT)
    twin = _twin(scan, start=False)
    assert signal.getsignal(signal.SIGINT) is not before
    twin.close()
    twin.close()
    assert signal.getsignal(signal.SIGINT) is before


def test_run_twin_until_stopped():
    stop = threading.Event()
    lines = []
    timer = threading.Timer(0.4, stop.set)
    timer.start()
    sent = run_twin(StandInDemo(), StandInPhantom(), port=0, fps=30.0, pose_rate=50.0, size=SIZE, stop=stop,
                    print_fn=lines.append)
    assert "listening on 127.0.0.1:" in lines[0] and "IgtlSource" in lines[0]
    assert sent == {"video": 0, "pose": 0}  # nobody connected
    assert "stopped" in lines[-1]


# -- a raw server: faults the twin does not make -------------------------------------
class RawServer:
    """Accepts one client, sends it ``prelude`` (for open()), waits for ``go`` (the
    test started the device), then sends ``chunks``, pausing between them."""

    def __init__(self, prelude, chunks=(), pause_s=0.0, then=None):
        self.sock = socket.create_server(("127.0.0.1", 0))
        self.port = self.sock.getsockname()[1]
        self.prelude, self.chunks, self.pause_s = prelude, chunks, pause_s
        self.then = then  # chunks for a second connection, after the client gave up the first
        self.go, self.done = threading.Event(), threading.Event()
        self.thread = threading.Thread(target=self._serve, daemon=True)
        self.thread.start()

    def _serve(self):
        try:
            conn, _ = self.sock.accept()
        except OSError:
            return
        with conn:
            try:
                conn.sendall(b"".join(self.prelude))
                self.go.wait(5)
                for chunk in self.chunks:
                    conn.sendall(chunk)
                    time.sleep(self.pause_s)
                if self.then is None:
                    self.done.set()
                time.sleep(0.3 if self.then is None else 1.0)
            except OSError:
                pass
        if self.then is not None:
            try:
                conn, _ = self.sock.accept()
            except OSError:
                return
            with conn:
                conn.sendall(b"".join(self.then))
                self.done.set()
                time.sleep(0.3)

    def close(self):
        self.sock.close()
        self.thread.join()


def _image(i, shape=(1, 24, 32), dtype=np.uint8, version=2):
    msg = pyigtl.ImageMessage(np.full(shape, i % 250, dtype), device_name="Image", timestamp=1000.0 + i / 30)
    msg.header_version, msg.message_id = version, i & 0xFFFFFFFF  # the prelude (i < 0) tests the u32 wrap
    return msg.pack()


def _transform(i, matrix=None, metadata=None):
    msg = pyigtl.TransformMessage(np.eye(4) if matrix is None else matrix, device_name="ProbeToReference",
                                  timestamp=1000.0 + i / 30)
    msg.header_version, msg.message_id = 2, i & 0xFFFFFFFF
    msg.metadata = metadata or {}
    return msg.pack()


def _raw_source(chunks, view="video", pause_s=0.0, then=None):
    """Open a source on a raw server (6 good messages for open()), start it, collect."""
    make = _image if view == "video" else _transform
    server = RawServer([make(i) for i in range(-6, 0)], chunks, pause_s, then)
    src = IgtlSource(port=server.port, first_message_timeout_s=2.0)
    dev = src.video_device() if view == "video" else src.pose_device()
    dev.open()
    dev.start()
    server.go.set()
    server.done.wait(5)
    got = _drain(dev, 0.2)
    src.close()
    server.close()
    return dev, got


def test_headers_split_across_slow_packets_are_kept():
    # pyigtl's client drops a header that arrives in pieces more than 10 ms apart
    stream = b"".join(_image(i) for i in range(4))
    pieces = [stream[i : i + 29] for i in range(0, len(stream), 29)]
    dev, got = _raw_source(pieces[:6] + [b"".join(pieces[6:])], pause_s=0.03)
    assert dev.stats.crc_errors == 0 and dev.stats.resyncs == 0
    assert [s.seq for s in got] == [0, 1, 2, 3]


def test_crc_error_is_counted_and_the_gap_dropped():
    msgs = [bytearray(_image(i)) for i in range(6)]
    msgs[3][-5] ^= 0xFF  # corrupt one pixel of frame 3
    dev, got = _raw_source([bytes(m) for m in msgs])
    assert dev.stats.crc_errors == 1 and dev.stats.dropped == 1
    assert [s.seq for s in got] == [0, 1, 2, 4, 5]


def test_a_message_stalled_half_way_drops_the_connection(monkeypatch):
    import usdemo.acquire.igtl as igtl

    monkeypatch.setattr(igtl, "STALL_S", 0.3)
    dev, got = _raw_source([_image(0), _image(1)[:100]], then=[_image(i) for i in range(5, 8)])
    assert [s.seq for s in got] == [0, 5, 6, 7]
    assert dev.stats.reconnects == 1 and dev.stats.dropped == 4  # IDs 1 (cut short) to 4 never came


def test_reopening_is_not_a_reconnect(scan):
    with _twin(scan) as twin:
        src = IgtlSource(port=twin.port)
        pose = src.pose_device()
        for _ in range(2):
            pose.open()
            pose.start()
            assert _drain(pose, 0.1)
            pose.close()
        assert pose.stats.reconnects == 0


def test_garbage_puts_the_stream_out_of_step():
    dev, got = _raw_source([_image(0), _image(1), b"\xff" * 200])
    assert dev.stats.resyncs == 1 and [s.seq for s in got] == [0, 1]


def test_invalid_transforms_and_size_changes_are_dropped():
    bad = np.eye(4)
    bad[0, 0] = np.nan
    chunks = [_transform(0), _transform(1, matrix=bad),
              _transform(2, metadata={"ProbeToReferenceTransformStatus": "INVALID"}), _transform(3)]
    dev, got = _raw_source(chunks, view="pose")
    assert [s.seq for s in got] == [0, 3] and dev.stats.dropped == 2
    assert "INVALID" in dev.stats.last_error

    dev, got = _raw_source([_image(0), _image(1, shape=(1, 12, 16)), _image(2)])
    assert [s.seq for s in got] == [0, 2] and dev.stats.dropped == 1
    assert "close and open" in dev.stats.last_error


def test_unsupported_pixels_fail_open_with_the_reason():
    server = RawServer([_image(i, dtype=np.uint16) for i in range(3)])
    src = IgtlSource(port=server.port, first_message_timeout_s=2.0)
    with pytest.raises(DeviceError, match="8-bit"):
        src.video_device().open()
    server.go.set()
    src.close()
    server.close()


def test_header_layout_is_the_standard_one():
    raw = _transform(3)
    version, mtype, name, sec, frac, size, crc = struct.unpack("> H 12s 20s II Q Q", raw[:58])
    assert (version, mtype.rstrip(b"\0"), name.rstrip(b"\0"), sec) == (2, b"TRANSFORM", b"ProbeToReference", 1000)
    assert size == len(raw) - 58
