"""A simulated ATI Net F/T box: RDT over UDP and netftapi2.xml over HTTP, on loopback.

The twin samples one :class:`SimulatedScan`: record k of the box's life is acquired
when its own sample clock reads k / rate, i.e. at scan time origin + k / (rate * (1 +
ppm)); the wrench there (probe frame, N and N*m) is turned into sensor-frame counts
with the box's calibration. Records go out one per datagram (realtime) or
``records_per_datagram`` at a time (buffered), each datagram when its last record is
acquired, plus a transport delay. Faults (per datagram): loss, duplication,
reordering, junk datagrams (garbage_rate), transport jitter, the box going silent and
unreachable, or rebooting (``disconnect_mode``), clock offset and drift. Scheduling is
by absolute deadlines, so the twin keeps 7000 records/s without drifting behind.

Like the real box it streams to the last client that sent a start, restarts
rdt_sequence at 1 on every start, and counts ft_sequence from power-up at the internal
rate. ``ledger`` lists every datagram in the order it was sent, so tests can check a
driver's counters exactly.
"""

from __future__ import annotations

import collections

import dataclasses
import heapq
import http.server
import math
import select
import socket
import threading
import time

import numpy as np

from usdemo.acquire.netft_config import ProbeFrame, force_scale, torque_scale
from usdemo.acquire.netft_protocol import (
    CMD_SET_SOFTWARE_BIAS,
    CMD_START_BUFFERED,
    CMD_START_REALTIME,
    CMD_STOP,
    MAX_RECORDS_PER_DATAGRAM,
    RECORD_SIZE,
    SEQ_MOD,
    pack_records,
    unpack_request,
)
from usdemo.acquire.threads import DeviceThreads
from usdemo.errors import ConfigError, DeviceError
from usdemo.sim.devices.faults import Faults
from usdemo.sim.devices.scan import SimulatedScan

SATURATED = 0x80020000  # error summary + saturation or A/D error
LEDGER_SIZE = 100_000  # datagrams the twin remembers (ledger, lateness): the newest; older ones are dropped
_INT32 = (-(1 << 31), (1 << 31) - 1)


@dataclasses.dataclass(frozen=True)
class Sent:
    """One datagram of the ledger, in the order the twin handed it to the network."""

    kind: str  # "data", "dup" (second copy), "junk" (malformed), "lost" (never reached the client)
    addr: tuple[str, int]
    rdt: tuple[int, ...]  # rdt_sequence of each record (empty for junk)
    host_ns: int


@dataclasses.dataclass
class _Boot:
    origin_s: float  # scan time at which the box's sample clock read 0
    k_min: int | None = None
    k_max: int | None = None


class NetFTTwin:
    def __init__(
        self,
        scan: SimulatedScan,
        faults: Faults | None = None,
        rate_hz: int = 1000,
        host: str = "127.0.0.1",
        udp_port: int = 0,
        http_port: int = 0,
        counts_per_force: float = 2_000_000,
        counts_per_torque: float = 3_500_000,
        force_unit: str = "N",
        torque_unit: str = "Nm",
        records_per_datagram: int = 10,
        internal_rate_hz: int | None = None,
        sensor_to_probe: ProbeFrame | None = None,
        disconnect_mode: str = "unreachable",
        lose_commands: int = 0,
    ) -> None:
        if int(rate_hz) != rate_hz or not 1 <= rate_hz <= 7000:
            raise ConfigError(f"Net F/T twin rate must be a whole number of Hz in 1-7000, got {rate_hz!r}")
        if not 1 <= records_per_datagram <= MAX_RECORDS_PER_DATAGRAM:
            raise ConfigError(f"Net F/T twin records_per_datagram must be 1-{MAX_RECORDS_PER_DATAGRAM}")
        if disconnect_mode not in ("unreachable", "reboot"):
            raise ConfigError("Net F/T twin disconnect_mode must be 'unreachable' or 'reboot'")
        self.scan, self.faults = scan, faults or Faults()
        self.rate_hz = int(rate_hz)
        # ft_sequence counts at the internal rate; a whole multiple of the RDT rate keeps
        # the counts-per-record ratio exact, as the box's decimation does.
        self.internal_rate_hz = int(internal_rate_hz or self.rate_hz * max(1, round(7000 / self.rate_hz)))
        self.counts_per_force, self.counts_per_torque = float(counts_per_force), float(counts_per_torque)
        self.force_unit, self.torque_unit = force_unit, torque_unit
        self._to_counts = np.array(
            [counts_per_force / force_scale(force_unit)] * 3 + [counts_per_torque / torque_scale(torque_unit)] * 3
        )
        self.records_per_datagram = int(records_per_datagram)
        self.frame = sensor_to_probe or ProbeFrame()
        self.disconnect_mode = disconnect_mode
        self._lose_commands = int(lose_commands)
        self.status = 0  # status word put into every record (tests set it)
        self._rng = self.faults.rng(salt=0x4E4654)
        self._speed = 1.0 + self.faults.drift_ppm * 1e-6
        self._boots = [_Boot(origin_s=-self.faults.clock_offset_s / self._speed)]
        self._bias = np.zeros(6, dtype=np.int64)
        self._lock = threading.Lock()
        # the newest LEDGER_SIZE datagrams (as the IMU twin keeps its log): a twin that runs for hours
        # inside the window must not grow without end
        self._ledger: collections.deque[Sent] = collections.deque(maxlen=LEDGER_SIZE)
        self._commands: list[tuple[int, int, tuple[str, int], int]] = []
        self._lateness_ns: collections.deque[int] = collections.deque(maxlen=LEDGER_SIZE)
        self._heap: list = []
        self._counter = 0
        self._held: tuple | None = None
        self._client: tuple[str, int] | None = None
        self._active = False
        self._n, self._remaining, self._k_next, self._k_stream0 = 1, None, 0, 0
        self._off = False
        self._window = self._disconnect_window()
        self._threads = DeviceThreads()
        self._halt = self._threads.halt
        self._udp = self._bind_udp(host, udp_port)
        self.host, self.udp_port = self._udp.getsockname()[:2]
        self._http = self._bind_http(host, http_port)
        self.http_port = self._http.server_address[1]

    # ---- public -------------------------------------------------------------------------

    def start(self) -> "NetFTTwin":
        if not self._threads.started and not self._halt.is_set():
            self._threads.start(("netft-twin-udp", self._serve_udp),
                                ("netft-twin-http", lambda: self._http.serve_forever(poll_interval=0.05)))
        return self

    def close(self) -> None:
        if self._halt.is_set():
            return
        self._halt.set()
        if self._threads.started:
            self._http.shutdown()
        self._threads.stop(timeout=2.0)
        self._http.server_close()
        self._udp.close()

    def __enter__(self) -> "NetFTTwin":
        return self.start()

    def __exit__(self, *exc: object) -> None:
        self.close()

    @property
    def url(self) -> str:
        return f"http://{self.host}:{self.http_port}/netftapi2.xml"

    @property
    def client(self) -> tuple[str, int] | None:
        """Where the stream goes now (the last client that sent a start), None when stopped."""
        return self._client if self._active else None

    @property
    def commands(self) -> list[tuple[int, int, tuple[str, int], int]]:
        """(command, count, sender, host_ns) of every request that reached the box."""
        with self._lock:
            return list(self._commands)

    @property
    def ledger(self) -> list[Sent]:
        with self._lock:
            return list(self._ledger)

    def lateness_ns(self) -> np.ndarray:
        """How late each datagram was generated after its deadline (the twin's own lag)."""
        with self._lock:
            return np.array(self._lateness_ns, dtype=np.int64)

    def xml(self) -> bytes:
        return (
            '<?xml version="1.0" encoding="utf-8"?>\n<netft>'
            "<prodname>usdemo Net F/T twin</prodname><setserial>TWIN-0001</setserial>"
            # counts per unit are whole numbers on a real box (clients parse them with int()/atoi())
            f"<cfgcpf>{round(self.counts_per_force)}</cfgcpf><cfgcpt>{round(self.counts_per_torque)}</cfgcpt>"
            f"<scfgfu>{self.force_unit}</scfgfu><scfgtu>{self.torque_unit}</scfgtu>"
            f"<comrdtrate>{self.rate_hz}</comrdtrate><runrate>{self.internal_rate_hz}</runrate>"
            f"<comrdtbsiz>{self.records_per_datagram}</comrdtbsiz></netft>\n"
        ).encode()

    def slot_of(self, sample) -> tuple[int, int]:
        """(boot, k): which record of which power-up of the box a sample is.

        Exact from the sample's ft_sequence (the twin knows its own counter); its recv_ns
        only tells apart power-ups, whose counters both start at 0.
        """
        ft = getattr(sample, "ft_sequence", None)
        if ft is None:
            raise TypeError("NetFTTwin.true_ns needs a NetFTSample (with ft_sequence)")
        recv_ns = getattr(sample, "recv_ns", None)
        i_rate, r_rate = self.internal_rate_hz, self.rate_hz
        for index in range(len(self._boots) - 1, -1, -1):
            boot = self._boots[index]
            if boot.k_max is None:
                continue
            ft_hi = boot.k_max * i_rate // r_rate
            ft_u = ft_hi - ((ft_hi - int(ft)) % SEQ_MOD)
            k = -((-ft_u * r_rate) // i_rate)  # exact inverse of ft = floor(k * I / R)
            if k < boot.k_min:
                continue
            # ft_sequence restarts at every power-up, so a record of an earlier power-up can
            # carry a number this one also used; only the one acquired before it arrived is it.
            if recv_ns is not None and self._slot_ns(index, np.array([k]))[0] > recv_ns:
                continue
            return index, k
        raise ValueError(f"ft_sequence {ft} was never sent by this twin")

    def true_ns(self, sample) -> int:
        """The host monotonic time at which the box acquired this sample."""
        boot, k = self.slot_of(sample)
        return int(self._slot_ns(boot, np.array([k]))[0])

    # ---- clock model --------------------------------------------------------------------

    def _slot_ns(self, boot: int, k: np.ndarray) -> np.ndarray:
        scan_s = self._boots[boot].origin_s + k / (self.rate_hz * self._speed)
        return self.scan.t0_ns + np.round(scan_s * 1e9).astype(np.int64)

    def _first_slot_after(self, host_ns: int) -> int:
        scan_s = (host_ns - self.scan.t0_ns) * 1e-9
        boot = len(self._boots) - 1
        k = math.floor((scan_s - self._boots[boot].origin_s) * self.rate_hz * self._speed) + 1
        # Float rounding can put the estimate one slot off either way; settle it on the ns grid.
        while self._slot_ns(boot, np.array([k - 1]))[0] > host_ns:
            k -= 1
        while self._slot_ns(boot, np.array([k]))[0] <= host_ns:
            k += 1
        return k

    def _disconnect_window(self) -> tuple[int, int] | None:
        return self.faults.unplugged_window_ns(self.scan.t0_ns)

    def _unreachable(self, now: int) -> bool:
        w = self._window
        return w is not None and w[0] <= now < w[1]

    # ---- sockets ------------------------------------------------------------------------

    @staticmethod
    def _bind_udp(host: str, port: int) -> socket.socket:
        sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        try:
            sock.bind((host, port))
        except OSError as exc:
            sock.close()
            raise DeviceError(f"Net F/T twin cannot listen on udp {host}:{port} ({exc.strerror}); pick another port") from None
        sock.setblocking(False)
        return sock

    def _bind_http(self, host: str, port: int) -> http.server.ThreadingHTTPServer:
        twin = self

        class Handler(http.server.BaseHTTPRequestHandler):
            def do_GET(self) -> None:
                if twin._unreachable(time.monotonic_ns()):
                    self.close_connection = True  # the box is gone: no answer at all
                    return
                if self.path.split("?", 1)[0] != "/netftapi2.xml":
                    self.send_error(404)
                    return
                body = twin.xml()
                self.send_response(200)
                self.send_header("Content-Type", "text/xml")
                self.send_header("Content-Length", str(len(body)))
                self.end_headers()
                self.wfile.write(body)

            def log_message(self, *args: object) -> None:
                pass

        try:
            server = http.server.ThreadingHTTPServer((host, port), Handler)
        except OSError as exc:
            raise DeviceError(f"Net F/T twin cannot serve http on {host}:{port} ({exc.strerror}); pick another port") from None
        server.daemon_threads = True
        return server

    # ---- the box ------------------------------------------------------------------------

    def _serve_udp(self) -> None:
        while not self._halt.is_set():
            now = time.monotonic_ns()
            self._power(now)
            self._generate(now)
            self._flush(time.monotonic_ns())
            wake = self._next_event_ns()
            timeout = 0.05 if wake is None else min(0.05, max(0.0, (wake - time.monotonic_ns()) * 1e-9))
            try:
                readable, _, _ = select.select([self._udp], [], [], timeout)
            except (OSError, ValueError):
                return  # socket closed under us: the twin is shutting down
            if readable:
                self._receive_commands()

    def _next_event_ns(self) -> int | None:
        times = []
        if self._active:
            times.append(int(self._slot_ns(len(self._boots) - 1, np.array([self._k_next + self._n_next() - 1]))[0]))
        if self._heap:
            times.append(self._heap[0][0])
        if self._window is not None:
            times.extend(t for t in self._window if t > time.monotonic_ns())
        return min(times) if times else None

    def _power(self, now: int) -> None:
        if self.disconnect_mode != "reboot" or self._window is None:
            return
        if not self._off and self._window[0] <= now < self._window[1]:
            self._off = True
            self._active = False  # power lost: the stream and the bias are forgotten
            self._held = None
        elif self._off and now >= self._window[1]:
            self._off = False
            self._bias[:] = 0
            self._boots.append(_Boot(origin_s=(self._window[1] - self.scan.t0_ns) * 1e-9))
            self._window = None

    def _receive_commands(self) -> None:
        while True:
            try:
                payload, addr = self._udp.recvfrom(2048)
            except (BlockingIOError, InterruptedError):
                return
            except OSError:
                return  # ICMP errors from a vanished client: nothing to do
            now = time.monotonic_ns()
            if self._unreachable(now):
                continue
            try:
                command, count = unpack_request(payload)
            except ValueError:
                continue  # the box ignores what is not an RDT request
            if self._lose_commands > 0:
                self._lose_commands -= 1
                continue
            with self._lock:
                self._commands.append((command, count, addr, now))
            self._handle(command, count, addr, now)

    def _handle(self, command: int, count: int, addr: tuple[str, int], now: int) -> None:
        if command in (CMD_START_REALTIME, CMD_START_BUFFERED):
            self._release_held(now)
            self._client = addr
            self._active = True
            self._n = 1 if command == CMD_START_REALTIME else self.records_per_datagram
            self._remaining = count if count > 0 else None
            self._k_next = self._first_slot_after(now)
            self._k_stream0 = self._k_next
        elif command == CMD_STOP:
            self._release_held(now)
            self._active = False
        elif command == CMD_SET_SOFTWARE_BIAS:
            self._bias = self._raw_counts(np.array([now]))[0]

    def _n_next(self) -> int:
        return self._n if self._remaining is None else min(self._n, self._remaining)

    def _raw_counts(self, host_ns: np.ndarray) -> np.ndarray:
        wrench = np.atleast_2d(np.asarray(self.scan.state_at_host(host_ns).wrench, dtype=np.float64))
        # Not clipped here: _generate clips after the bias and flags what did not fit.
        counts = np.round(self.frame.invert(wrench) * self._to_counts)
        return np.clip(counts, -(1 << 62), 1 << 62).astype(np.int64)

    def _generate(self, now: int) -> None:
        boot_index = len(self._boots) - 1
        boot = self._boots[boot_index]
        for _ in range(256):  # bounded, so commands are still answered while catching up
            if not self._active:
                return
            n = self._n_next()
            ks = np.arange(self._k_next, self._k_next + n)
            times = self._slot_ns(boot_index, ks)
            due = int(times[-1])
            if due > now:
                return
            raw = self._raw_counts(times)
            counts = raw - self._bias
            saturated = np.any((counts < _INT32[0]) | (counts > _INT32[1]), axis=1)
            counts = np.clip(counts, *_INT32)
            status = np.where(saturated, self.status | SATURATED, self.status).astype(np.uint64)
            rdt = ks - self._k_stream0 + 1
            ft = ks * self.internal_rate_hz // self.rate_hz
            payload = pack_records(rdt, ft, status, counts)
            boot.k_min = int(ks[0]) if boot.k_min is None else boot.k_min
            boot.k_max = int(ks[-1])
            self._k_next += n
            if self._remaining is not None:
                self._remaining -= n
                if self._remaining <= 0:
                    self._active = False
            with self._lock:
                self._lateness_ns.append(time.monotonic_ns() - due)
            self._dispatch(payload, tuple(int(s) % SEQ_MOD for s in rdt), due)

    def _dispatch(self, payload: bytes, rdt: tuple[int, ...], due: int) -> None:
        """Apply the per-datagram faults and queue what reaches the wire."""
        f, rng = self.faults, self._rng
        lost, dup, hold, junk = rng.random(4) < (f.loss_rate, f.duplicate_rate, f.reorder_rate, f.garbage_rate)
        send_ns = due + int(round(float(f.delay_s(rng)) * 1e9))
        addr = self._client
        if junk:
            size = int(rng.integers(1, RECORD_SIZE))
            self._push(send_ns, rng.bytes(size), addr, "junk", ())
        if lost:
            with self._lock:
                self._ledger.append(Sent("lost", addr, rdt, due))
            return
        if hold and self._held is None:
            self._held = (payload, addr, rdt)  # goes out right after the next datagram
            return
        self._push(send_ns, payload, addr, "data", rdt)
        if dup:
            self._push(send_ns, payload, addr, "dup", rdt)
        self._release_held(send_ns)

    def _release_held(self, send_ns: int) -> None:
        if self._held is not None:
            payload, addr, rdt = self._held
            self._held = None
            self._push(send_ns, payload, addr, "data", rdt)

    def _push(self, send_ns: int, payload: bytes, addr, kind: str, rdt: tuple[int, ...]) -> None:
        self._counter += 1
        heapq.heappush(self._heap, (send_ns, self._counter, payload, addr, kind, rdt))

    def _flush(self, now: int) -> None:
        while self._heap and self._heap[0][0] <= now:
            _, _, payload, addr, kind, rdt = heapq.heappop(self._heap)
            if self._unreachable(now):
                kind = "lost"
            # Into the ledger before the bytes leave: a reader that counts the datagram
            # must find it there, however late this thread runs again.
            entry = Sent(kind, addr, rdt, now)
            with self._lock:
                self._ledger.append(entry)
            if kind == "lost":
                continue
            try:
                self._udp.sendto(payload, addr)
            except OSError:  # the client's port is gone
                with self._lock:
                    for i in range(len(self._ledger) - 1, -1, -1):  # it is among the newest
                        if self._ledger[i] is entry:
                            self._ledger[i] = Sent("lost", addr, rdt, now)
                            break


def run_twin(
    scan: SimulatedScan,
    stop: threading.Event,
    *,
    faults: Faults | None = None,
    rate_hz: int = 1000,
    records_per_datagram: int = 10,
    host: str = "127.0.0.1",
    udp_port: int = 49152,
    http_port: int = 8080,
    counts_per_force: float = 2_000_000,
    counts_per_torque: float = 3_500_000,
    out=print,
) -> None:
    """Serve a Net F/T twin until ``stop`` is set (for ``usdemo simdev ft``)."""
    with NetFTTwin(
        scan,
        faults,
        rate_hz=rate_hz,
        host=host,
        udp_port=udp_port,
        http_port=http_port,
        counts_per_force=counts_per_force,
        counts_per_torque=counts_per_torque,
        records_per_datagram=records_per_datagram,
    ) as twin:
        out(
            f"Net F/T twin: RDT on udp {twin.host}:{twin.udp_port}, calibration at {twin.url} "
            f"({twin.rate_hz} Hz, {twin.records_per_datagram} records per buffered datagram); stop with Ctrl+C"
        )
        stop.wait()
