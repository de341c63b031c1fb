"""ATI Net F/T driver: RDT over UDP, calibration from netftapi2.xml over HTTP.

A receiver thread takes each datagram the moment it arrives (so ``recv_ns`` is the
arrival time, not the time ``read`` happened to drain the socket), splits it into
records, accounts for loss / duplicates / reordering (``netft_sequence``), converts
counts to N and N*m in the probe frame, and queues :class:`NetFTSample` objects for
``read``. When no data comes for ``restart_after_s`` it resends the start command (the
command itself travels by UDP and can be lost, and a rebooted box forgets it). Stop is
sent on ``stop`` and again on ``close``. See docs/netft.md.
"""

from __future__ import annotations

import collections
import dataclasses
import socket
import threading
import time

import numpy as np

from usdemo.acquire.device import Device, DeviceInfo, Sample
from usdemo.acquire.netft_config import NetFTCalibration, ProbeFrame, fetch_calibration
from usdemo.acquire.netft_protocol import (
    CMD_SET_SOFTWARE_BIAS,
    CMD_START_BUFFERED,
    CMD_START_REALTIME,
    CMD_STOP,
    RDT_PORT,
    SEQ_MOD,
    MalformedDatagram,
    decode_status,
    pack_request,
    parse_datagram,
)
from usdemo.acquire.netft_sequence import RdtSequencer
from usdemo.acquire.threads import DeviceThreads
from usdemo.errors import ConfigError, DeviceError

MODES = {"realtime": CMD_START_REALTIME, "buffered": CMD_START_BUFFERED}


@dataclasses.dataclass(slots=True)
class NetFTSample(Sample):
    """A Sample plus the two fields of the RDT record the generic Sample has no room for."""

    ft_sequence: int = 0  # the box's internal sample counter (since power-up, wraps at 2^32)
    status: int = 0  # the record's status word (0 healthy; see decode_status)


class NetFT(Device):
    """An ATI Net F/T box streaming RDT records.

    ``data`` is (Fx, Fy, Fz, Tx, Ty, Tz) in N and N*m in the probe frame;
    ``device_t`` counts records at comrdtrate (continuous across restarts, wraps at
    2^32); ``seq`` is the raw rdt_sequence, which restarts at 1 on every start.
    """

    stream = "ft"

    def __init__(
        self,
        host: str,
        *,
        udp_port: int = RDT_PORT,
        http_port: int = 80,
        mode: str = "buffered",
        calibration: NetFTCalibration | None = None,
        counts_per_force: float | None = None,
        counts_per_torque: float | None = None,
        rate_hz: float | None = None,
        force_unit: str = "N",
        torque_unit: str = "N-m",
        probe_frame: ProbeFrame | None = None,
        restart_after_s: float = 0.5,
        http_timeout_s: float = 2.0,
        drain_s: float = 0.1,
        max_pending_s: float = 30.0,
    ) -> None:
        super().__init__()
        if mode not in MODES:
            raise ConfigError(f"Net F/T mode must be 'realtime' or 'buffered', got {mode!r}; fix the rig file")
        if restart_after_s <= 0:
            raise ConfigError(f"Net F/T restart_after_s must be positive, got {restart_after_s!r}; fix the rig file")
        self.host, self.udp_port, self.http_port, self.mode = host, int(udp_port), int(http_port), mode
        self._given_calibration = calibration
        self._user = dict(counts_per_force=counts_per_force, counts_per_torque=counts_per_torque, rate_hz=rate_hz)
        self._units = (force_unit, torque_unit)
        self.probe_frame = probe_frame or ProbeFrame()
        self.restart_after_s, self.http_timeout_s, self.drain_s = float(restart_after_s), float(http_timeout_s), float(drain_s)
        self.max_pending_s = float(max_pending_s)
        self.calibration: NetFTCalibration | None = None
        self.info: DeviceInfo | None = None
        self._sock: socket.socket | None = None
        self._threads = DeviceThreads()
        self._halt = self._threads.halt
        self._cond = threading.Condition()
        self._pending: collections.deque[NetFTSample] = collections.deque()
        self._streaming = False
        self._stopping = False
        self._fatal = ""
        self._error_from = ""  # what set stats.last_error, so recovery clears only its own message
        self._health = dict(datagrams=0, status_warnings=0, status_errors=0, last_status=0, overflowed=0)
        self._last_data_ns = 0
        self._last_start_ns = 0
        self._lost = False

    # ---- life cycle ---------------------------------------------------------------------

    def open(self) -> DeviceInfo:
        if self.info is not None:
            return self.info
        warnings: list[str] = []
        self.calibration = cal = self._resolve_calibration(warnings)
        self._scale = cal.si_scale()
        ratio = cal.internal_rate_hz / cal.rate_hz if cal.internal_rate_hz else None
        self._sequencer = RdtSequencer(self.stats, cal.rate_hz, ft_per_record=ratio)
        self._max_pending = max(1000, int(cal.rate_hz * self.max_pending_s))
        self._sock = self._connect()
        frame = self.probe_frame
        self.info = DeviceInfo(
            stream="ft",
            source=f"netft:{self.host}",
            nominal_rate_hz=cal.rate_hz,
            units="N,N,N,N*m,N*m,N*m",
            shape=(6,),
            device_clock="seq_u32",
            device_clock_hz=cal.rate_hz,
            device_clock_wrap=SEQ_MOD,
            warnings=warnings,
            extra=dict(
                mode=self.mode,
                udp_port=self.udp_port,
                counts_per_force=cal.counts_per_force,
                counts_per_torque=cal.counts_per_torque,
                force_unit=cal.force_unit,
                torque_unit=cal.torque_unit,
                internal_rate_hz=cal.internal_rate_hz,
                buffer_size=cal.buffer_size,
                calibration_source=cal.source,
                serial=cal.serial,
                sensor_to_probe=dict(matrix=frame.rotation.tolist(), sign=frame.sign),
                seq="rdt_sequence, restarts at 1 on every start command",
                device_t="rdt_sequence made continuous across restarts, records at comrdtrate",
            ),
        )
        return self.info

    def start(self) -> None:
        if self._sock is None:
            raise DeviceError("Net F/T is not open; call open() before start()")
        if self._streaming:
            return
        self._flush_socket()
        self._threads.stop()  # a receiver that ended on its own
        self._stopping = False
        self._streaming = True
        self._last_data_ns = 0
        self._send_start()
        self._threads.start((f"netft-{self.host}", self._receive_loop))

    def read(self, timeout: float = 0.1) -> list[Sample]:
        if self._sock is None and not self._pending:
            raise DeviceError("Net F/T is not open; call open() and start() before read()")
        with self._cond:
            self._cond.wait_for(lambda: self._pending or self._fatal, timeout)
            out = list(self._pending)
            self._pending.clear()
        if not out and self._fatal:
            raise DeviceError(self._fatal)
        return out

    def stop(self) -> None:
        if not self._streaming:
            return
        self._stopping = True  # no start resends from here on
        self._send(CMD_STOP)
        # Datagrams already on the wire still arrive after the stop: keep receiving until
        # the line has been quiet for drain_s (at most 1 s), so none of them is lost.
        deadline = time.monotonic() + 1.0
        while time.monotonic() < deadline and self._threads.running:
            quiet_s = (time.monotonic_ns() - max(self._last_data_ns, self._last_start_ns)) * 1e-9
            if quiet_s >= self.drain_s:
                break
            time.sleep(min(0.01, self.drain_s))
        self._threads.stop(timeout=2.0)
        self._streaming = False
        self.stats.connected = False

    def close(self) -> None:
        if self._sock is None:
            return
        self.stop()
        # Always (again): the stop sent by stop() travels by UDP and may have been lost.
        self._send(CMD_STOP)
        self._sock.close()
        self._sock = None
        self.info = None  # a later open() reads the calibration afresh

    def bias(self) -> None:
        """Tell the box to zero its readings at the current load (software bias, command 0x0042)."""
        if self._sock is None:
            raise DeviceError("Net F/T is not open; call open() before bias()")
        self._send(CMD_SET_SOFTWARE_BIAS)

    @property
    def local_address(self) -> tuple[str, int] | None:
        """The (host, port) the box streams to, while open."""
        return self._sock.getsockname()[:2] if self._sock is not None else None

    def health(self) -> dict:
        """DeviceStats plus the Net F/T's own counters (status words, streams, re-anchors)."""
        out = self.stats.as_dict()
        out.update(self._health)
        seq = getattr(self, "_sequencer", None)
        out.update(streams=seq.streams if seq else 0, rebases=seq.rebases if seq else 0, stale=seq.stale if seq else 0)
        return out

    # ---- set-up -------------------------------------------------------------------------

    def _resolve_calibration(self, warnings: list[str]) -> NetFTCalibration:
        if self._given_calibration is not None:
            return self._given_calibration
        user = self._user
        try:
            cal = fetch_calibration(self.host, self.http_port, self.http_timeout_s)
        except DeviceError as exc:
            if None in user.values():
                raise DeviceError(
                    f"{exc}; without it pass counts_per_force, counts_per_torque and rate_hz "
                    "(from the sensor's calibration sheet and the box's RDT rate)"
                ) from None
            cal = NetFTCalibration(
                counts_per_force=float(user["counts_per_force"]),
                counts_per_torque=float(user["counts_per_torque"]),
                force_unit=self._units[0],
                torque_unit=self._units[1],
                rate_hz=float(user["rate_hz"]),
                source="user",
            )
            warnings.append(
                f"calibration not read from the box ({exc}); using counts_per_force={cal.counts_per_force:g}, "
                f"counts_per_torque={cal.counts_per_torque:g} {cal.force_unit}/{cal.torque_unit}, "
                f"rate {cal.rate_hz:g} Hz as given"
            )
            return cal
        given = dict(counts_per_force=cal.counts_per_force, counts_per_torque=cal.counts_per_torque, rate_hz=cal.rate_hz)
        for name, value in user.items():
            if value is not None and float(value) != given[name]:
                warnings.append(f"{name}={value:g} from the rig file ignored: the box reports {given[name]:g}")
        return cal

    def _connect(self) -> socket.socket:
        try:
            family, kind, proto, _, address = socket.getaddrinfo(self.host, self.udp_port, socket.AF_INET, socket.SOCK_DGRAM)[0]
        except socket.gaierror as exc:
            raise DeviceError(f"cannot resolve Net F/T host {self.host!r} ({exc.strerror}); check the address") from None
        sock = socket.socket(family, kind, proto)
        try:
            # A big receive buffer rides out a stalled reader thread without kernel drops.
            sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 4 << 20)
            # connect() makes the kernel drop datagrams from anyone but the box.
            sock.connect(address)
        except OSError as exc:
            sock.close()
            raise DeviceError(f"cannot reach Net F/T {self.host}:{self.udp_port} ({exc.strerror}); check the network") from None
        sock.settimeout(min(0.05, self.restart_after_s / 4))
        return sock

    def _flush_socket(self) -> None:
        """Discard datagrams left from an earlier stream, so they are not taken for new ones."""
        sock = self._sock
        sock.setblocking(False)
        try:
            while True:
                sock.recv(2048)
        except (BlockingIOError, ConnectionRefusedError, InterruptedError):
            pass
        finally:
            sock.settimeout(min(0.05, self.restart_after_s / 4))

    def _send(self, command: int) -> None:
        if self._sock is None:
            return
        try:
            self._sock.send(pack_request(command))
        except OSError as exc:  # UDP send fails only locally (no route); the resend logic copes
            self._set_error(f"error: cannot send to Net F/T {self.host}:{self.udp_port} ({exc.strerror})", "link")

    def _send_start(self) -> None:
        self._sequencer.expect_restart()
        self._last_start_ns = time.monotonic_ns()
        self._send(MODES[self.mode])

    def _set_error(self, message: str, source: str) -> None:
        self.stats.last_error = message
        self._error_from = source

    def _clear_error(self, source: str) -> None:
        if self._error_from == source:
            self.stats.last_error = ""
            self._error_from = ""

    # ---- receiver thread ----------------------------------------------------------------

    def _receive_loop(self) -> None:
        sock = self._sock
        buf = bytearray(2048)
        try:
            while not self._halt.is_set():
                try:
                    n = sock.recv_into(buf)
                except socket.timeout:
                    self._check_silence()
                    continue
                except ConnectionRefusedError:
                    # ICMP port unreachable: the host is up but nothing listens on the RDT port.
                    self._set_error(f"error: Net F/T {self.host}:{self.udp_port} refused the stream; check the box", "link")
                    self._check_silence()
                    self._halt.wait(0.01)
                    continue
                recv_ns = time.monotonic_ns()
                self._on_datagram(bytes(buf[:n]), recv_ns)
        except Exception as exc:  # a bug or a closed socket: make read() say so instead of going quiet
            if not self._halt.is_set():
                with self._cond:
                    self._fatal = f"Net F/T receiver stopped ({type(exc).__name__}: {exc}); close and reopen the device"
                    self._cond.notify_all()
                self.stats.connected = False

    def _check_silence(self) -> None:
        if self._stopping:
            return
        now = time.monotonic_ns()
        since = (now - max(self._last_data_ns, self._last_start_ns)) * 1e-9
        if since < self.restart_after_s:
            return
        if self.stats.connected:
            self._lost = True
        self.stats.connected = False
        silent_s = (now - (self._last_data_ns or self._last_start_ns)) * 1e-9
        self._set_error(
            f"error: no data from Net F/T {self.host}:{self.udp_port} for {silent_s:.1f} s, start resent; "
            "check power, cable, and that no other program took the stream",
            "silence",
        )
        self.stats.add(resyncs=1)
        self._send_start()

    def _on_datagram(self, payload: bytes, recv_ns: int) -> None:
        self._health["datagrams"] += 1
        try:
            records = parse_datagram(payload)
        except MalformedDatagram as exc:
            self.stats.add(crc_errors=1)
            self._set_error(f"warning: {exc} from Net F/T; datagram ignored", "malformed")
            return
        self._last_data_ns = recv_ns
        if not self.stats.connected:
            self.stats.connected = True
            if self._lost:
                self.stats.add(reconnects=1)
                self._lost = False
            self._clear_error("silence")
            self._clear_error("link")
        wrench = self.probe_frame.apply(records["counts"].astype(np.float64) * self._scale)
        rdt, ft, status = records["rdt_sequence"], records["ft_sequence"], records["status"]
        samples = []
        sequencer = self._sequencer
        rebases, accept = sequencer.rebases, sequencer.accept
        for i in range(len(records)):
            device_t = accept(int(rdt[i]), int(ft[i]), recv_ns)
            if device_t is None:
                continue
            word = int(status[i])
            if word or self._health["last_status"]:
                self._on_status(word)
            samples.append(
                NetFTSample(wrench[i], recv_ns, device_t=device_t, seq=int(rdt[i]), ft_sequence=int(ft[i]), status=word)
            )
        if sequencer.rebases != rebases:
            self._set_error(
                "warning: Net F/T restarted (its sample counter went back); "
                "device time re-anchored on host receive time, to within a few records",
                "rebase",
            )
        if samples:
            self.stats.add(received=len(samples))
            self._enqueue(samples)

    def _on_status(self, word: int) -> None:
        report = decode_status(word)
        if report.severity == "warning":
            self._health["status_warnings"] += 1
        elif report.severity == "error":
            self._health["status_errors"] += 1
        if word != self._health["last_status"]:
            self._health["last_status"] = word
            if word:
                self._set_error(report.message, "status")
            else:
                self._clear_error("status")

    def _enqueue(self, samples: list[NetFTSample]) -> None:
        with self._cond:
            self._pending.extend(samples)
            excess = len(self._pending) - self._max_pending
            if excess > 0:
                # Nobody is reading: keep the newest, and say how many were thrown away.
                for _ in range(excess):
                    self._pending.popleft()
                self._health["overflowed"] += excess
                self.stats.add(dropped=excess)
                self._set_error(
                    f"error: {self._health['overflowed']} Net F/T samples discarded because nothing read them; "
                    "the recorder is not keeping up",
                    "overflow",
                )
            self._cond.notify_all()
