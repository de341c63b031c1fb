"""The IMU driver: quaternions from the ICM-20948 board over USB serial (pyserial).

A reader thread owns the port: it timestamps bytes the moment they arrive (so a slow
consumer never delays ``recv_ns``), parses them (docs/imu-protocol.md), counts what
was lost, and survives an unplug by reopening the port until the board is back.
``read()`` only hands over what the thread queued.
"""

from __future__ import annotations

import collections
import threading
import time

import serial

from usdemo.acquire.device import Device, DeviceInfo, Sample
from usdemo.acquire.imu_protocol import (
    DEFAULT_MAX_NORM_ERROR,
    DEVICE_CLOCK_HZ,
    DEVICE_CLOCK_WRAP,
    MAX_FRAME_SIZE,
    PROTOCOLS,
    ParserCounts,
    make_parser,
)
from usdemo.acquire.imu_sequence import SequenceTracker
from usdemo.acquire.threads import DeviceThreads
from usdemo.errors import ConfigError, DeviceError

# Bytes per sample on the wire, for the baud-rate check (CSV: a typical printed line).
_BYTES_PER_SAMPLE = {"frame": MAX_FRAME_SIZE, "csv": 64, "auto": 64}
# Past this many bytes without one valid reading, the link speaks something else.
_NO_FRAMES_BYTES = 4096
_MAX_CHUNK = 65536
_OWN_COUNTERS = ("restarts", "queue_overflow", "bytes")


class ImuSerial(Device):
    """An IMU board on a serial port or any pyserial URL (loop://, socket://, a pty).

    ``protocol``: "frame" (binary frames, float32 or Q30), "csv" (text lines) or
    "auto" (whichever valid readings arrive first). ``Sample.data`` is the quaternion
    (w, x, y, z) as the board sent it; ``Sample.device_t`` the raw u32 microsecond
    clock; ``Sample.seq`` the board's u16 counter unwrapped (it starts at the first
    sample's counter and counts every sample since, lost ones included), so
    ``dropped`` equals the holes in ``seq``.
    """

    stream = "imu"

    def __init__(
        self,
        port: str,
        baudrate: int = 921600,
        protocol: str = "auto",
        nominal_rate_hz: float = 200.0,
        *,
        read_timeout_s: float = 0.02,
        reconnect_interval_s: float = 0.25,
        silence_s: float = 1.0,
        max_norm_error: float = DEFAULT_MAX_NORM_ERROR,
        max_queue_s: float = 60.0,
    ):
        super().__init__()
        if protocol not in PROTOCOLS:
            raise ConfigError(f"unknown IMU protocol {protocol!r}: use one of {', '.join(PROTOCOLS)}")
        if not nominal_rate_hz > 0:
            raise ConfigError(f"IMU nominal rate must be positive, got {nominal_rate_hz!r} Hz")
        if not baudrate > 0:
            raise ConfigError(f"IMU baud rate must be positive, got {baudrate!r}")
        self.port = port
        self.baudrate = int(baudrate)
        self.protocol = protocol
        self.nominal_rate_hz = float(nominal_rate_hz)
        self.read_timeout_s = read_timeout_s
        self.reconnect_interval_s = reconnect_interval_s
        self.silence_s = silence_s
        self._parser = make_parser(protocol, max_norm_error)
        self._tracker = SequenceTracker(self.nominal_rate_hz)
        self._serial: serial.SerialBase | None = None
        self._info: DeviceInfo | None = None
        self._queue: collections.deque[Sample] = collections.deque()
        self._max_queue = max(10, int(max_queue_s * self.nominal_rate_hz))
        self._cond = threading.Condition()
        self._threads = DeviceThreads()
        self._stop = self._threads.halt
        self._failure: BaseException | None = None
        self._counted = ParserCounts()  # the current parser's counts already accounted for
        # Parser counts over all connections, and more; every key exists from the start so
        # counters() can copy it while the reader thread updates it.
        self._totals = collections.Counter(dict.fromkeys([*ParserCounts().as_dict(), *_OWN_COUNTERS], 0))
        self._last_recv_ns = 0
        self._down_since_ns = 0
        self._down_reason = ""

    # -- life cycle --------------------------------------------------------------

    def open(self) -> DeviceInfo:
        if self._info is not None:
            return self._info
        try:
            self._serial = self._connect()
        except (serial.SerialException, OSError, ValueError) as e:
            raise DeviceError(
                f"cannot open the IMU port {self.port!r} ({_reason(e)}); check that the board is "
                "plugged in and the port name (e.g. /dev/ttyACM0, COM3, socket://host:port)"
            ) from None
        self.stats.connected = True
        self._info = DeviceInfo(
            stream="imu",
            source=f"serial:{self.port}",
            nominal_rate_hz=self.nominal_rate_hz,
            units="quaternion wxyz",
            shape=(4,),
            device_clock="us_u32",
            device_clock_hz=DEVICE_CLOCK_HZ,
            device_clock_wrap=DEVICE_CLOCK_WRAP,
            warnings=self._baud_warnings(),
            extra={"protocol": self.protocol, "baudrate": self.baudrate, "port": self.port},
        )
        return self._info

    def start(self) -> None:
        if self._info is None:
            raise DeviceError("the IMU is not open: call open() before start()")
        if self._threads.started:
            return
        self._tracker.reset()
        self._threads.start((f"imu-reader {self.port}", self._run))

    def read(self, timeout: float = 0.1) -> list[Sample]:
        with self._cond:
            if not self._queue and self._threads.started:
                self._cond.wait(timeout)
            out = list(self._queue)
            self._queue.clear()
        if not out and self._failure is not None:
            raise DeviceError(f"the IMU reader stopped: {_reason(self._failure)}; close and reopen the IMU")
        return out

    def stop(self) -> None:
        if self._threads.started:
            self._threads.stop()

    def close(self) -> None:
        self.stop()
        if self._serial is not None:
            _close_quietly(self._serial)
            self._serial = None
        self._info = None
        self.stats.connected = False

    # -- what the GUI and the recorder may show ------------------------------------

    @property
    def detected_protocol(self) -> str | None:
        """"frame" or "csv" once readings arrived (with protocol="auto": which one won)."""
        if self.protocol != "auto":
            return self.protocol
        return self._parser.detected

    @property
    def device_text(self) -> list[str]:
        """The last text lines the board printed (its boot banner names the firmware)."""
        return list(getattr(self._parser, "text", []))

    def counters(self) -> dict[str, int]:
        """Counters beyond DeviceStats, over all connections: the parser's detail
        (bad_quaternions, text_lines, skipped_bytes, ...), board restarts, queue overflow."""
        return dict(self._totals)

    # -- the reader thread ---------------------------------------------------------

    def _connect(self) -> serial.SerialBase:
        ser = serial.serial_for_url(self.port, baudrate=self.baudrate, timeout=self.read_timeout_s)
        if self.port.startswith("/dev/ttyUSB") and hasattr(ser, "set_low_latency_mode"):
            try:
                ser.set_low_latency_mode(True)  # FTDI adapters otherwise batch for 16 ms
            except (OSError, ValueError):
                pass  # best effort; the latency only widens the timestamp spread
        return ser

    def _run(self) -> None:
        try:
            self._reader_loop()
        except BaseException as e:  # a bug must surface in read(), not die silently
            self._failure = e
            self.stats.connected = False
            self.stats.last_error = f"IMU reader stopped: {_reason(e)}"
            with self._cond:
                self._cond.notify_all()

    def _reader_loop(self) -> None:
        ser = self._serial
        if ser is not None:
            try:
                # Bytes that waited while nobody read would get a late recv_ns: drop them.
                ser.reset_input_buffer()
            except OSError as e:
                ser = self._unplugged(ser, e)
        self._sync_parser_counts()
        self._parser.reset()
        self._counted = ParserCounts()
        last_bytes_ns = time.monotonic_ns()
        silent_reported = False
        bytes_since_valid = 0
        while not self._stop.is_set():
            if ser is None:
                ser = self._reconnect()
                last_bytes_ns, silent_reported = time.monotonic_ns(), False
                continue
            try:
                # read(n) blocks until n bytes or the timeout: ask only for what is there.
                # (socket:// reports 1 while anything is there, hence the loop.)
                chunk = ser.read(ser.in_waiting or 1)
                while len(chunk) < _MAX_CHUNK and (waiting := ser.in_waiting):
                    chunk += ser.read(waiting)
            except OSError as e:  # SerialException is an OSError
                ser = self._unplugged(ser, e)
                continue
            now = time.monotonic_ns()
            if not chunk:
                if not silent_reported and now - last_bytes_ns > self.silence_s * 1e9:
                    silent_reported = True
                    self.stats.last_error = (
                        f"no data from the IMU on {self.port} for {self.silence_s:g} s; "
                        "check that the firmware is streaming"
                    )
                continue
            last_bytes_ns, silent_reported = now, False
            self._totals["bytes"] += len(chunk)
            readings = self._parser.feed(chunk)
            bytes_since_valid = 0 if readings else bytes_since_valid + len(chunk)
            if bytes_since_valid > _NO_FRAMES_BYTES:
                bytes_since_valid = 0
                self.stats.last_error = (
                    f"the IMU on {self.port} sends bytes but no valid readings (protocol={self.protocol}); "
                    "check the protocol, the baud rate and the firmware version"
                )
            self._deliver(readings, now)
            self._sync_parser_counts()

    def _deliver(self, readings, now: int) -> None:
        samples = []
        lost = gaps = duplicates = backward = 0
        for r in readings:
            step = self._tracker.step(r.seq, r.device_us, now)
            if not step.accepted:
                duplicates += step.kind == "duplicate"
                backward += step.kind == "backward"
                continue
            if step.kind == "restart":
                self._totals["restarts"] += 1
                self.stats.last_error = (
                    f"the IMU restarted: its sequence and clock began again ({step.lost} samples "
                    "of the new boot were lost before the first one arrived)"
                )
            if step.lost:
                lost += step.lost
                gaps += 1
            # Strictly increasing: frames of one chunk share an arrival time, +1 ns apiece.
            recv = max(now, self._last_recv_ns + 1)
            self._last_recv_ns = recv
            samples.append(Sample(data=r.quat, recv_ns=recv, device_t=r.device_us, seq=step.seq))
        overflow = 0
        with self._cond:
            for s in samples:
                if len(self._queue) >= self._max_queue:
                    self._queue.popleft()
                    overflow += 1
                self._queue.append(s)
            if samples:
                self._cond.notify_all()
        if overflow:
            self._totals["queue_overflow"] += overflow
            self.stats.last_error = f"IMU samples were not read for {self._max_queue / self.nominal_rate_hz:g} s; oldest dropped"
        self.stats.add(
            received=len(samples) - overflow,
            dropped=lost + overflow,
            gaps=gaps + (overflow > 0),
            duplicates=duplicates,
            reordered=backward,
        )

    def _sync_parser_counts(self) -> None:
        now = self._parser.counts.as_dict()
        delta = {k: v - getattr(self._counted, k) for k, v in now.items()}
        self._totals.update(delta)
        if delta["crc_errors"] or delta["resyncs"]:
            self.stats.add(crc_errors=delta["crc_errors"], resyncs=delta["resyncs"])
        if delta["bad_quaternions"]:
            self.stats.last_error = "the IMU sent a quaternion that is NaN or not of unit length; sample rejected"
        self._counted = ParserCounts(**now)

    def _unplugged(self, ser: serial.SerialBase, error: BaseException) -> None:
        """Mark the board gone; the loop then calls _reconnect until it is back."""
        _close_quietly(ser)
        self._serial = None
        self._down_since_ns = time.monotonic_ns()
        self._down_reason = _reason(error)
        self.stats.connected = False
        self.stats.last_error = (
            f"IMU disconnected ({self._down_reason}); reopening {self.port} every {self.reconnect_interval_s:g} s"
        )
        return None

    def _reconnect(self) -> serial.SerialBase | None:
        if self._stop.wait(self.reconnect_interval_s):
            return None
        try:
            ser = self._connect()
        except (OSError, ValueError):
            return None  # still unplugged
        try:
            ser.reset_input_buffer()
        except OSError:
            _close_quietly(ser)  # gone again at once
            return None
        # A new connection: bytes of a frame cut by the unplug must not join the next one.
        self._sync_parser_counts()
        self._parser.reset()
        self._counted = ParserCounts()
        self._tracker.note_reconnect()
        self._serial = ser
        self.stats.add(reconnects=1)
        self.stats.connected = True
        down_s = (time.monotonic_ns() - self._down_since_ns) * 1e-9
        self.stats.last_error = f"IMU reconnected on {self.port} after {down_s:.1f} s ({self._down_reason})"
        return ser

    def _baud_warnings(self) -> list[str]:
        need = _BYTES_PER_SAMPLE[self.protocol] * 10 * self.nominal_rate_hz  # 8N1: 10 bits a byte
        if self.baudrate >= need:
            return []
        return [
            f"{self.baudrate} baud carries fewer than {self.nominal_rate_hz:g} {self.protocol} samples/s "
            f"(needs about {need:.0f}); raise baudrate= (USB CDC ports such as /dev/ttyACM* ignore it)"
        ]


def _close_quietly(ser: serial.SerialBase) -> None:
    try:
        ser.close()
    except OSError:
        pass  # an unplugged port may fail to close; it is gone either way


def _reason(error: BaseException) -> str:
    text = str(error).strip().splitlines()
    return text[0] if text else type(error).__name__
