"""The OpenIGTLink twin: a pyigtl server streaming IMAGE + TRANSFORM from one scan, like PLUS.

Frame ``k`` is acquired at ``T_k = scan.t0_ns + k / fps`` and shows the probe at
``T_k``; pose ``j`` at ``T_j = scan.t0_ns + j / pose_rate``. Like PLUS, the twin
stamps each message header with its own clock (UTC, through the Faults clock offset
and drift): a frame with ``T_k + latency`` (the injected video latency), a pose with
``T_j``; it sends at that instant plus the transport delay. With header version 2 the
message ID is ``k`` (or ``j``), so a lost message leaves a gap the receiver can count.

pyigtl's server is used for listening and its message classes for packing, but the
twin writes each packed message straight to the client's socket: pyigtl's outgoing
queue holds 100 messages and silently discards the oldest when a client reads slowly,
which would make the twin, not the receiver, lose frames. The server accepts one
client at a time, as pyigtl's does.
"""

from __future__ import annotations

import collections
import signal
import socket
import socketserver
import threading
import time
from typing import Callable

import numpy as np
from scipy.spatial.transform import Rotation

from usdemo.acquire.device import Sample
from usdemo.acquire.threads import DeviceThreads
from usdemo.errors import ConfigError
from usdemo.sim.devices.faults import Faults
from usdemo.sim.devices.scan import SimulatedScan
from usdemo.sim.devices.video import FrameRenderer, sample_states


MAX_BACKLOG_S = 0.5


class _TwinHandler(socketserver.BaseRequestHandler):
    def handle(self) -> None:
        self.server.usdemo_twin._serve_client(self.request)


class IgtlTwin:
    """A PLUS-like OpenIGTLink server on loopback. Construct it in the main thread
    (pyigtl installs SIGINT/SIGTERM handlers; :meth:`close` puts the old ones back).
    ``port=0`` picks a free port (see :attr:`port`). ``size`` is (width, height)."""

    def __init__(
        self,
        scan: SimulatedScan,
        phantom,
        port: int = 0,
        fps: float = 30.0,
        pose_rate: float = 100.0,
        size: tuple[int, int] = (640, 480),
        *,
        faults: Faults | None = None,
        latency_ms: float = 0.0,
        render_size: tuple[int, int] | None = None,
        image_device: str = "Image",
        transform_device: str = "ProbeToReference",
        header_version: int = 2,
        grayscale: bool = False,
        start: bool = True,
    ):
        import pyigtl  # the optional extra usdemo[igtl]; imported here so the module always loads

        if threading.current_thread() is not threading.main_thread():
            raise ConfigError("construct IgtlTwin in the main thread: pyigtl installs signal handlers there")
        if fps <= 0 or pose_rate <= 0:
            raise ConfigError(f"the IGTL twin needs positive rates (got {fps} fps, {pose_rate} Hz)")
        if header_version not in (1, 2):
            raise ConfigError(f"OpenIGTLink header version {header_version} is not 1 or 2")
        self._pyigtl = pyigtl
        self.scan, self.fps, self.pose_rate = scan, float(fps), float(pose_rate)
        self.faults = faults or Faults()
        self.latency_ns = round(latency_ms * 1e6)
        self.renderer = FrameRenderer(phantom, size, render_size)
        # Half a period for rendering: packing (CRC64) and sending need time too.
        self.render_ms = self.renderer.fit(sample_states(scan), 0.5e3 / self.fps)
        self.image_device, self.transform_device = image_device, transform_device
        self.header_version, self.grayscale = header_version, grayscale
        # The sender's clock reads UTC, as PLUS's does: UTC at scan start, then Faults.
        self._utc0_ns = time.time_ns() - time.monotonic_ns() + scan.t0_ns
        self.sent = {"video": 0, "pose": 0}
        self.last_sent: dict[str, int | None] = {"video": None, "pose": None}  # index of the last message sent
        # The indices sent lately, so a test can compare what arrived with what left.
        self.recent_sent = {"video": collections.deque(maxlen=100_000), "pose": collections.deque(maxlen=100_000)}
        self.skipped = {"video": 0, "pose": 0}  # lost on purpose (Faults.loss_rate)
        self.overruns = 0  # frames given up because the twin fell more than MAX_BACKLOG_S behind
        self._send_lock = threading.Lock()
        self._client: socket.socket | None = None
        self._down = False  # inside a Faults disconnect window: no client is served
        self._closing = False
        self._threads = DeviceThreads()
        self._halt = self._threads.halt
        self._rng = {"video": self.faults.rng(salt=0x16710), "pose": self.faults.rng(salt=0x16711)}
        self._next = {"video": None, "pose": None}
        try:
            self._server = pyigtl.OpenIGTLinkServer(port=int(port), local_server=True, start_now=False)
        except OSError as exc:
            raise ConfigError(f"the IGTL twin cannot listen on port {port} ({exc.strerror}); pick another port") from None
        self._old_handlers = dict(self._server._previous_signal_handlers)
        self._server.RequestHandlerClass = _TwinHandler
        self._server.usdemo_twin = self
        self._serve_thread = threading.Thread(target=self._server.serve_forever, kwargs={"poll_interval": 0.05},
                                              name="igtl twin server", daemon=True)
        self._serve_thread.start()
        if start:
            self.start()

    @property
    def host(self) -> str:
        return self._server.server_address[0]

    @property
    def port(self) -> int:
        return self._server.server_address[1]

    @property
    def client_connected(self) -> bool:
        return self._client is not None

    # -- the clock model the receiver never sees -----------------------------------------
    def _grid_ns(self, index: int | np.ndarray, rate: float):
        return self.scan.t0_ns + np.round(np.asarray(index, dtype=np.float64) * 1e9 / rate).astype(np.int64)

    def frame_time_ns(self, k):
        return self._grid_ns(k, self.fps)

    def pose_time_ns(self, j):
        return self._grid_ns(j, self.pose_rate)

    def _stamp_s(self, host_ns: int) -> float:
        offset_s = float(self.faults.device_time_s((host_ns - self.scan.t0_ns) * 1e-9))
        return (self._utc0_ns + round(offset_s * 1e9)) * 1e-9

    def true_ns(self, sample: Sample) -> int:
        """True acquisition time of a sample received from this twin (from its device_t)."""
        scan_s = float(self.faults.true_time_s((int(sample.device_t) - self._utc0_ns) * 1e-9))
        if np.shape(sample.data) == (4,):
            return int(self.pose_time_ns(round(scan_s * self.pose_rate)))
        return int(self.frame_time_ns(round((scan_s - self.latency_ns * 1e-9) * self.fps)))

    # -- life cycle ---------------------------------------------------------------------
    def start(self) -> None:
        if self._threads.started:
            return
        now = time.monotonic_ns()
        loops = []
        for name, rate, body in (("video", self.fps, self._video_loop), ("pose", self.pose_rate, self._pose_loop)):
            first = int(np.ceil((now - self.scan.t0_ns) * rate * 1e-9)) + 1
            self._next[name] = max(first, self._next[name] or 0)
            loops.append((f"igtl twin {name}", body))
        self._threads.start(*loops)

    def stop(self) -> None:
        self._threads.stop()

    def close(self) -> None:
        if self._closing:
            return
        self.stop()
        self._closing = True
        self._drop_client()
        self._server.stop()
        self._serve_thread.join(timeout=5)
        if threading.current_thread() is threading.main_thread():
            for sig, handler in self._old_handlers.items():
                signal.signal(sig, handler)

    def __enter__(self) -> "IgtlTwin":
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    # -- the connection -----------------------------------------------------------------
    def _serve_client(self, sock: socket.socket) -> None:
        if self._down or self._closing:
            return  # the "server" is unplugged: the connection closes at once
        with self._send_lock:
            self._client = sock
            self._server._connected = True
        sock.settimeout(0.1)
        try:
            while not self._closing and self._client is sock:
                try:
                    if not sock.recv(65536):  # clients may send GET_/STT_ requests: read, ignore
                        break
                except socket.timeout:
                    continue
                except OSError:
                    break
        finally:
            with self._send_lock:
                if self._client is sock:
                    self._client = None
                    self._server._connected = False

    def _drop_client(self) -> None:
        with self._send_lock:
            sock, self._client = self._client, None
        if sock is not None:
            try:
                sock.shutdown(socket.SHUT_RDWR)
            except OSError:
                pass

    def _send(self, packed: bytes) -> bool:
        with self._send_lock:
            sock = self._client
            if sock is None:
                return False
            try:
                sock.sendall(packed)
                return True
            except OSError:
                self._client = None
                return False

    def _unplugged(self, t_ns: int) -> bool:
        down = self.faults.unplugged_at(t_ns, self.scan.t0_ns)
        if down and not self._down:
            self._down = True
            self._drop_client()
        elif not down and self._down:
            self._down = False
        return down

    # -- the streams ------------------------------------------------------------------
    def _schedule(self, name: str, rate: float):
        """Yield (index, acquisition ns, send ns) for each message due, honouring faults."""
        rng = self._rng[name]
        while not self._halt.is_set():
            i = self._next[name]
            self._next[name] = i + 1
            t_ns = int(self._grid_ns(i, rate))
            lost = rng.random() < self.faults.loss_rate
            send_ns = t_ns + (self.latency_ns if name == "video" else 0) + round(float(self.faults.delay_s(rng)) * 1e9)
            if self._unplugged(t_ns):
                self._halt.wait(max(0.0, (send_ns - time.monotonic_ns()) * 1e-9))
                continue
            if lost:
                self.skipped[name] += 1
                continue
            yield i, t_ns, send_ns

    def _wait_until(self, send_ns: int) -> bool:
        wait_s = (send_ns - time.monotonic_ns()) * 1e-9
        return not (wait_s > 0 and self._halt.wait(wait_s))

    def _finish(self, name: str, msg, index: int, send_ns: int) -> None:
        msg.header_version = self.header_version
        msg.message_id = index & 0xFFFFFFFF
        packed = msg.pack()
        if self._wait_until(send_ns) and self._send(packed):
            self.sent[name] += 1
            self.last_sent[name] = index
            self.recent_sent[name].append(index)

    def _video_loop(self) -> None:
        for k, t_ns, send_ns in self._schedule("video", self.fps):
            # Late frames are still sent (a server buffers them); only a backlog beyond
            # MAX_BACKLOG_S is given up, so a renderer too slow for the rate cannot
            # make the twin fall ever further behind.
            if time.monotonic_ns() > send_ns + MAX_BACKLOG_S * 1e9:
                self.overruns += 1
                continue
            frame = self.renderer.render(self.scan.state_at_host(np.array([t_ns])), k,
                                         float(self.scan.scan_time_s(t_ns)))
            if self.grayscale:  # a B-mode frame as PLUS sends it: one component, shape (1, H, W)
                image = np.ascontiguousarray(frame[np.newaxis, :, :, 1])
            else:
                image = frame[np.newaxis]
            msg = self._pyigtl.ImageMessage(image, device_name=self.image_device,
                                            timestamp=self._stamp_s(t_ns + self.latency_ns))
            self._finish("video", msg, k, send_ns)

    def _pose_loop(self) -> None:
        for j, t_ns, send_ns in self._schedule("pose", self.pose_rate):
            state = self.scan.state_at_host(np.array([t_ns]))
            q = np.asarray(state.quat_wxyz, dtype=np.float64)[0]
            matrix = np.eye(4)
            matrix[:3, :3] = Rotation.from_quat([q[1], q[2], q[3], q[0]]).as_matrix()
            matrix[:2, 3] = np.asarray(state.offset_mm, dtype=np.float64)[0][:2]
            msg = self._pyigtl.TransformMessage(matrix, device_name=self.transform_device, timestamp=self._stamp_s(t_ns))
            self._finish("pose", msg, j, send_ns)


def run_twin(
    demonstration,
    phantom,
    port: int = 18944,
    fps: float = 30.0,
    pose_rate: float = 100.0,
    size: tuple[int, int] = (640, 480),
    stop: threading.Event | None = None,
    *,
    faults: Faults | None = None,
    latency_ms: float = 0.0,
    render_size: tuple[int, int] | None = None,
    header_version: int = 2,
    grayscale: bool = False,
    print_fn: Callable[[str], None] = print,
) -> dict[str, int]:
    """Run the twin in the foreground until ``stop`` is set (or Ctrl-C); returns the
    number of messages sent per stream. Call it from the main thread."""
    stop = stop or threading.Event()
    twin = IgtlTwin(SimulatedScan(demonstration), phantom, port=port, fps=fps, pose_rate=pose_rate, size=size,
                    faults=faults, latency_ms=latency_ms, render_size=render_size,
                    header_version=header_version, grayscale=grayscale)
    try:
        w, h = size
        print_fn(
            f"OpenIGTLink twin listening on {twin.host}:{twin.port}: IMAGE '{twin.image_device}' {w}x{h} @ {fps:g} fps"
            f"{' (grey)' if grayscale else ''}, TRANSFORM '{twin.transform_device}' @ {pose_rate:g} Hz; "
            f"connect with IgtlSource('{twin.host}', {twin.port})"
        )
        while not stop.wait(0.2):
            pass
    finally:
        twin.close()
    print_fn(f"OpenIGTLink twin stopped: sent {twin.sent['video']} frames and {twin.sent['pose']} poses")
    return dict(twin.sent)
