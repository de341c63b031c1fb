"""OpenIGTLink source: IMAGE and TRANSFORM messages from a PLUS server (or 3D Slicer).

One TCP connection carries two streams, so :class:`IgtlSource` owns the connection
and hands out two :class:`~usdemo.acquire.device.Device` views of it:

- ``source.video_device()``: IMAGE messages named ``image_device`` as ``video``
  samples, (H, W, 3) uint8 RGB (a grey B-mode frame, shape (1, H, W), is repeated
  into three channels);
- ``source.pose_device()``: TRANSFORM messages named ``transform_device`` as ``imu``
  samples, the rotation as a unit quaternion wxyz with w >= 0. The translation is
  not part of the stream (the quality model uses orientation only); the latest full
  matrix is kept in ``pose_device().last_matrix``.

Each view is opened, started, read, stopped and closed on its own; the connection
lives while either view is open. Messages are read by one thread into a queue per
view, so a slow reader loses nothing. pyigtl's own client is not used for transport:
in 0.3.4 it keeps only the latest message per device, drops a header that arrives
split across 10 ms, never verifies CRC64, and after the server goes away it spins a
core at 100 % without reconnecting. pyigtl still decodes every message body.

Times: ``device_t`` is the header timestamp (seconds + 2^-32 fractions) in integer
nanoseconds of the sender's clock (``device_clock="ns_igtl"``; UTC for PLUS), or
None when the sender leaves it zero. ``seq`` is the header-v2 message ID when the
sender numbers its messages, else a receive counter. Lost messages are counted from
message-ID gaps, or else from timestamp gaps longer than 1.5 periods.
"""

from __future__ import annotations

import abc
import collections
import socket
import struct
import threading
import time

import numpy as np
from scipy.spatial.transform import Rotation

from usdemo.acquire.device import Device, DeviceInfo, Sample
from usdemo.acquire.frame_queue import FrameGapDetector, SampleQueue
from usdemo.acquire.threads import DeviceThreads
from usdemo.errors import ConfigError, DeviceError

try:  # an optional extra: usdemo[igtl]
    from pyigtl.messages import CRC64, MessageBase
except ImportError:  # pragma: no cover - exercised only where pyigtl is absent
    CRC64 = MessageBase = None

HEADER = struct.Struct("> H 12s 20s II Q Q")
MAX_BODY_BYTES = 1 << 30  # a larger body means the stream is out of step, not a real image
STALL_S = 5.0


class _Reject(Exception):
    """A message that arrived but cannot become a sample (counted as dropped)."""


class _OutOfStep(Exception):
    """The byte stream no longer starts a header where one is expected."""


class IgtlSource:
    """A connection to an OpenIGTLink server, presented as a video and a pose Device."""

    def __init__(
        self,
        host: str = "127.0.0.1",
        port: int = 18944,
        image_device: str = "Image",
        transform_device: str = "ProbeToReference",
        *,
        connect_timeout_s: float = 5.0,
        first_message_timeout_s: float = 5.0,
        reconnect_s: float = 0.5,
        verify_crc: bool = True,
        max_buffer_mb: float = 256.0,
    ):
        if MessageBase is None:
            raise ConfigError("the OpenIGTLink source needs pyigtl; install it with: pip install 'usdemo[igtl]'")
        if not 0 < int(port) < 65536:
            raise ConfigError(f"OpenIGTLink port {port} is out of range; PLUS uses 18944 by default")
        self.host, self.port = host, int(port)
        self.connect_timeout_s = connect_timeout_s
        self.first_message_timeout_s = first_message_timeout_s
        self.reconnect_s = reconnect_s
        self.verify_crc = verify_crc
        self.max_buffer_bytes = int(max_buffer_mb * 2**20)
        self._video = IgtlVideoDevice(self, image_device)
        self._pose = IgtlPoseDevice(self, transform_device)
        self._lock = threading.Lock()
        self._users: set[_IgtlStream] = set()
        self._threads = DeviceThreads()
        self._halt = self._threads.halt
        self._sock: socket.socket | None = None
        self._connected_once = False
        self._returning = False
        self._state = threading.Condition()
        self.connected = False
        self.last_error = ""
        self.seen: collections.Counter[tuple[str, str]] = collections.Counter()

    def video_device(self) -> "IgtlVideoDevice":
        return self._video

    def pose_device(self) -> "IgtlPoseDevice":
        return self._pose

    def close(self) -> None:
        self._video.close()
        self._pose.close()

    @property
    def address(self) -> str:
        return f"{self.host}:{self.port}"

    def describe_seen(self) -> str:
        if not self.seen:
            return "nothing"
        return ", ".join(f"{t} '{n}' ({c})" for (t, n), c in self.seen.most_common())

    # -- views share the connection -------------------------------------------------
    def _acquire(self, view: "_IgtlStream") -> None:
        with self._lock:
            self._users.add(view)
            if not self._threads.started:
                self._connected_once = self._returning = False
                self._threads.start((f"igtl {self.address}", self._run))
        with self._state:
            self._state.wait_for(lambda: self.connected, timeout=self.connect_timeout_s)
            if self.connected:
                return
        self._release(view)
        raise DeviceError(
            f"cannot connect to the OpenIGTLink server at {self.address} ({self.last_error or 'no answer'}); "
            "start PlusServer (or Slicer's OpenIGTLinkIF) on that port, or fix host and port"
        )

    def _release(self, view: "_IgtlStream") -> None:
        with self._lock:
            self._users.discard(view)
            if self._users or not self._threads.started:
                return
            threads = self._threads.detach()
            sock = self._sock
        if sock is not None:
            try:
                sock.shutdown(socket.SHUT_RDWR)
            except OSError:
                pass
        self._threads.join(threads)

    def _views(self) -> list["_IgtlStream"]:
        with self._lock:
            return list(self._users)

    # -- the reader thread --------------------------------------------------------------
    def _run(self) -> None:
        while not self._halt.is_set():
            try:
                sock = socket.create_connection((self.host, self.port), timeout=min(self.connect_timeout_s, 2.0))
            except OSError as exc:
                self._set_state(False, f"{exc.strerror or exc}")
                self._halt.wait(self.reconnect_s)
                continue
            sock.settimeout(0.2)  # wake up to notice stop requests
            self._sock = sock
            self._set_state(True, "")
            try:
                while not self._halt.is_set():
                    self._read_message(sock)
            except _OutOfStep as exc:
                for view in self._views():
                    view.stats.add(resyncs=1)
                self._set_state(False, f"stream out of step ({exc}); reconnecting")
            except (OSError, ConnectionError) as exc:
                self._set_state(False, f"connection lost ({exc}); reconnecting every {self.reconnect_s:g} s")
            except Exception as exc:  # a bug must not end the stream silently
                self._set_state(False, f"reader failed ({exc!r}); reconnecting")
            finally:
                self._sock = None
                sock.close()
            if not self._halt.is_set():
                self._halt.wait(self.reconnect_s)
        self._set_state(False, "closed")

    def _set_state(self, connected: bool, error: str) -> None:
        with self._state:
            # A re-connect counts once messages flow again: a server that accepts and
            # at once hangs up (PLUS starting, a twin "unplugged") has not come back.
            self._returning = connected and self._connected_once
            self._connected_once |= connected
            self.connected, self.last_error = connected, error
            for view in self._views():
                view.stats.connected = connected
                view.stats.last_error = "" if connected else f"{self.address}: {error}"
            self._state.notify_all()

    def _recv_exact(self, sock: socket.socket, n: int, started: bool = False) -> bytearray:
        """``n`` bytes, however many pieces they come in. Waiting for a message to begin
        is not bounded (a server may pause), but a message stalled half-way for
        STALL_S is: the connection is then treated as lost."""
        buf = bytearray(n)
        view, got = memoryview(buf), 0
        last_progress = time.monotonic()
        while got < n:
            if self._halt.is_set():
                raise ConnectionError("stopped")
            try:
                k = sock.recv_into(view[got:], n - got)
            except socket.timeout:
                if (started or got) and time.monotonic() - last_progress > STALL_S:
                    raise ConnectionError(f"a message stalled half-way for {STALL_S:g} s") from None
                continue
            if k == 0:
                raise ConnectionError("the server closed the connection")
            got += k
            last_progress = time.monotonic()
        return buf

    def _read_message(self, sock: socket.socket) -> None:
        raw = self._recv_exact(sock, HEADER.size)
        version, mtype, name, sec, frac, size, crc = HEADER.unpack(raw)
        try:
            mtype = mtype.rstrip(b"\0 ").decode("ascii")
            name = name.rstrip(b"\0 ").decode("utf-8")
        except UnicodeDecodeError:
            raise _OutOfStep("unreadable message header") from None
        if not (1 <= version <= 3) or not mtype.isprintable() or not mtype or size > MAX_BODY_BYTES:
            raise _OutOfStep(f"implausible header: version {version}, type {mtype!r}, {size} bytes")
        body = self._recv_exact(sock, size, started=True)
        recv_ns = time.monotonic_ns()
        if self._returning:
            self._returning = False
            for view in self._views():
                view.stats.add(reconnects=1)
        self.seen[(mtype, name)] += 1
        for view in self._views():
            if view.message_type == mtype and view.device_name == name:
                view._arrived(version, sec, frac, crc, body, recv_ns)


class _IgtlStream(Device):
    """One message type and device name of an :class:`IgtlSource`, as a Device."""

    message_type = ""

    def __init__(self, source: IgtlSource, device_name: str):
        super().__init__()
        self.source, self.device_name = source, device_name
        self._queue = SampleQueue(self.stats, source.max_buffer_bytes)
        self._info: DeviceInfo | None = None
        self._opened = False
        self._started = False
        self._cond = threading.Condition()
        self._first: np.ndarray | None = None  # the first message's sample: its shape
        self._first_error = ""
        self._header_version: int | None = None
        self._times: collections.deque[float] = collections.deque(maxlen=16)  # header (or receive) times, s
        self._ids: collections.deque[int] = collections.deque(maxlen=16)  # header-v2 message IDs
        self._gaps = FrameGapDetector(None)
        self._counter = 0
        self._last_id: int | None = None
        self._ids_usable: bool | None = None  # does the sender number its messages?

    @property
    def info(self) -> DeviceInfo | None:
        return self._info

    # -- Device ---------------------------------------------------------------------------
    def open(self) -> DeviceInfo:
        if self._info is not None:
            return self._info
        self.source._acquire(self)
        self._opened = True
        try:
            self._info = self._await_first()
        except BaseException:
            self._opened = False
            self.source._release(self)
            raise
        self.stats.connected = self.source.connected
        return self._info

    def _await_first(self) -> DeviceInfo:
        timeout = self.source.first_message_timeout_s
        with self._cond:
            if not self._cond.wait_for(lambda: self._first is not None or self._first_error, timeout=timeout):
                raise DeviceError(
                    f"no {self.message_type} message named '{self.device_name}' from {self.source.address} within "
                    f"{timeout:g} s; the server sends: {self.source.describe_seen()}. "
                    "Use one of those names or fix the PLUS OutputChannel"
                )
            if self._first is None:
                raise DeviceError(f"{self.message_type} '{self.device_name}' from {self.source.address}: {self._first_error}")
            # A few more messages give the rate; PLUS streams at 10-60 Hz, so this is brief.
            self._cond.wait_for(lambda: len(self._times) >= 6, timeout=1.0)
            times, ids = list(self._times), list(self._ids)
        intervals = np.diff(times)
        intervals = intervals[intervals > 0]
        rate = float(1.0 / np.median(intervals)) if len(intervals) else 0.0
        warnings = [] if rate > 0 else ["the message rate could not be measured; drop detection learns it later"]
        self._gaps = FrameGapDetector(rate or None)
        if len(ids) >= 2:
            self._ids_usable = bool(np.all(np.diff(np.asarray(ids, dtype=np.int64)) > 0))
        return self._make_info(rate, warnings)

    def start(self) -> None:
        self.open()
        with self._cond:
            self._queue.clear()
            self._gaps.reset()
            self._last_id = None
            self._started = True

    def read(self, timeout: float = 0.1) -> list[Sample]:
        return self._queue.get_all(timeout)

    def stop(self) -> None:
        with self._cond:
            self._started = False

    def close(self) -> None:
        self.stop()
        if self._opened:
            self._opened = False
            self.source._release(self)
        with self._cond:
            self._info, self._first, self._first_error = None, None, ""
            self._times.clear()
            self._ids.clear()
        self.stats.connected = False

    # -- called by the reader thread -----------------------------------------------------
    def _arrived(self, version: int, sec: int, frac: int, crc: int, body: bytearray, recv_ns: int) -> None:
        device_ns = None if sec == 0 and frac == 0 else sec * 1_000_000_000 + ((frac * 1_000_000_000 + (1 << 31)) >> 32)
        t_s = device_ns * 1e-9 if device_ns is not None else recv_ns * 1e-9
        with self._cond:
            need_first = self._first is None and not self._first_error
            started = self._started
        if not (started or need_first):
            self._note(t_s, version, body)
            return
        # A message that fails its CRC or cannot be decoded is not tracked: the gap it
        # leaves in the message IDs (or times) counts it as dropped.
        if self.source.verify_crc and CRC64(bytes(body)) != crc:
            self.stats.add(crc_errors=1)
            self.stats.last_error = f"{self.message_type} '{self.device_name}' failed its CRC64 check; dropped"
            return
        try:
            msg = MessageBase.create_message(self.message_type)
            msg.unpack({"header_version": version, "message_type": self.message_type,
                        "device_name": self.device_name, "timestamp": 0.0, "body_size": len(body)}, bytes(body))
        except Exception as exc:
            self.stats.last_error = f"{self.message_type} '{self.device_name}' dropped: cannot decode it ({exc!r})"
            return
        try:
            data, reason = self._convert(msg), ""
        except _Reject as exc:
            data, reason = None, str(exc)
        with self._cond:
            if need_first:
                self._first, self._first_error = data, reason
                self._header_version = version
            self._note(t_s, version, body)
            if not self._started:
                return
            seq = self._track(version, msg.message_id, t_s)
        if data is None:
            self.stats.add(dropped=1)
            self.stats.last_error = f"{self.message_type} '{self.device_name}' dropped: {reason}"
            return
        self.stats.add(received=1)
        self._queue.put(Sample(data=data, recv_ns=recv_ns, device_t=device_ns, seq=seq))

    def _note(self, t_s: float, version: int, body: bytearray) -> None:
        """Keep the times (for the rate) and IDs (are they a count?) of recent messages."""
        with self._cond:
            self._times.append(t_s)
            if version >= 2 and len(body) >= 12:
                self._ids.append(struct.unpack_from("> I", body, 8)[0])  # in the extended header
            self._cond.notify_all()

    def _track(self, version: int, message_id: int, t_s: float) -> int:
        """The sample's seq; counts the messages lost before it."""
        lost = 0
        use_ids = version >= 2 and self._ids_usable is not False
        if use_ids and self._last_id is not None:
            d = (message_id - self._last_id + 2**31) % 2**32 - 2**31  # the IDs are u32 and wrap
            if self._ids_usable is None:
                self._ids_usable = use_ids = d > 0
            if use_ids and d > 1:
                lost = d - 1
            elif use_ids and d <= 0:  # the sender restarted its numbering (PLUS restarted)
                self.stats.add(resyncs=1)
        if use_ids:
            self._last_id = message_id
        else:
            lost = self._gaps.update(t_s)
        if lost:
            self.stats.add(dropped=lost, gaps=1)
        self._counter += 1
        return message_id if use_ids else self._counter - 1

    def _source_label(self) -> str:
        return f"igtl://{self.source.address}/{self.device_name}"

    @abc.abstractmethod
    def _convert(self, msg) -> np.ndarray:
        """The sample data of a decoded message; raises _Reject when it cannot be one."""

    @abc.abstractmethod
    def _make_info(self, rate: float, warnings: list[str]) -> DeviceInfo:
        """The DeviceInfo, once the first message gave the shape."""


class IgtlVideoDevice(_IgtlStream):
    """IMAGE messages as video samples. The frame size is fixed at open(): frames of
    another size (PLUS changed the imaging depth) are dropped and reported; close and
    open the device to take the new size."""

    stream = "video"
    message_type = "IMAGE"

    def _convert(self, msg) -> np.ndarray:
        img = np.asarray(msg.image)
        if img.ndim == 3:
            img = img[..., np.newaxis]
        if img.ndim != 4 or img.shape[0] != 1:
            raise _Reject(f"a {img.shape} volume is not a single 2-D frame")
        if img.dtype != np.uint8:
            raise _Reject(f"{img.dtype} pixels are not supported; make the server send 8-bit (UCHAR) images")
        frame = img[0]
        channels = frame.shape[2]
        if channels == 1:
            frame = np.repeat(frame, 3, axis=2)
        elif channels in (3, 4):
            frame = frame[..., :3].copy()  # the decoded pixels are a read-only view of the message
        else:
            raise _Reject(f"{channels}-component images are not supported (1, 3 or 4)")
        if self._info is not None and frame.shape != self._info.shape:
            raise _Reject(
                f"the frame size changed from {self._info.shape[1]}x{self._info.shape[0]} to "
                f"{frame.shape[1]}x{frame.shape[0]}; close and open the source to record the new size"
            )
        return frame

    def _make_info(self, rate: float, warnings: list[str]) -> DeviceInfo:
        return DeviceInfo(
            stream="video", source=self._source_label(), nominal_rate_hz=rate, units="RGB uint8",
            shape=tuple(self._first.shape), device_clock="ns_igtl", device_clock_hz=1e9, warnings=warnings,
            extra={"message": "IMAGE", "device_name": self.device_name, "header_version": self._header_version},
        )


class IgtlPoseDevice(_IgtlStream):
    """TRANSFORM messages as orientation samples (quaternion wxyz, w >= 0)."""

    stream = "imu"
    message_type = "TRANSFORM"

    def __init__(self, source: IgtlSource, device_name: str):
        super().__init__(source, device_name)
        self.last_matrix: np.ndarray | None = None  # the latest full 4x4 (translation in mm)

    def _convert(self, msg) -> np.ndarray:
        status = next((v for k, v in msg.metadata.items() if k.lower().endswith("transformstatus")), "OK")
        if str(status).upper() != "OK":
            raise _Reject(f"the server marks it {status} (tool out of view?)")
        m = np.asarray(msg.matrix, dtype=np.float64)
        r = m[:3, :3]
        if not np.all(np.isfinite(m)) or abs(np.linalg.det(r) - 1.0) > 0.05:
            raise _Reject("its 3x3 part is not a rotation")
        x, y, z, w = Rotation.from_matrix(r).as_quat()
        q = np.array([w, x, y, z])
        self.last_matrix = m
        return -q if w < 0 else q

    def _make_info(self, rate: float, warnings: list[str]) -> DeviceInfo:
        return DeviceInfo(
            stream="imu", source=self._source_label(), nominal_rate_hz=rate, units="quaternion wxyz",
            shape=(4,), device_clock="ns_igtl", device_clock_hz=1e9, warnings=warnings,
            extra={"message": "TRANSFORM", "device_name": self.device_name, "header_version": self._header_version,
                   "position": "the translation (mm) is not part of the imu stream; see IgtlPoseDevice.last_matrix"},
        )
