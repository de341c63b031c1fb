"""The IMU board's twin: real frames (docs/imu-protocol.md) written into a pty pair.

The board samples on its own clock: sample k is taken when its microsecond timer
reads a multiple of the period, so its true host time follows exactly from the
timer value and the clock model in :class:`Faults` (offset, drift). That is how
:meth:`ImuTwin.true_ns` recovers the truth from what a driver received.

An unplug is emulated as closely as a pty allows: the stable link the driver opens
disappears, the pty's master side closes (an open reader gets EIO, as from a vanished
/dev/ttyACM0), and after ``reconnect_after_s`` a new pty appears behind the same
link. A USB-powered board reboots when unplugged; ``reboot_on_reconnect=True``
restarts its counter and clock at zero and prints the boot banner again.
"""

from __future__ import annotations

import collections
import dataclasses
import math
import os
import shutil
import tempfile
import threading
import time

import numpy as np

from usdemo.acquire.device import Sample
from usdemo.acquire.imu_protocol import DEVICE_CLOCK_WRAP, SYNC, encode_csv_line, encode_frame
from usdemo.acquire.threads import DeviceThreads
from usdemo.errors import ConfigError, DeviceError
from usdemo.sim.devices.faults import Faults
from usdemo.sim.devices.scan import SimulatedScan

PROTOCOLS = ("frame", "frame-q30", "csv")
_RNG_SALT = 0x494D55  # "IMU": this twin's draws stay apart from the other twins'


@dataclasses.dataclass(frozen=True)
class SentRecord:
    """What the board produced for one sample, and what became of it."""

    seq: int  # the u16 counter on the wire
    device_us: int  # the u32 clock on the wire
    true_ns: int  # true acquisition time, host monotonic ns
    quat: np.ndarray  # (4,) wxyz the board encoded (w >= 0 for the Q30 form)
    fate: str  # "sent", "lost", "corrupted", "unplugged", "busy"
    epoch: int  # boots of the board since the twin started
    written_ns: int | None = None  # when the bytes went into the pty (late when the host is busy)


@dataclasses.dataclass
class TwinCounts:
    produced: int = 0
    sent: int = 0
    lost: int = 0  # dropped on purpose (Faults.loss_rate)
    corrupted: int = 0  # written with one byte changed (Faults.crc_error_rate)
    garbage_bursts: int = 0
    unplugged: int = 0  # produced while unplugged (board kept running)
    busy: int = 0  # nobody read and the pty buffer was full: dropped, as CDC does
    disconnects: int = 0
    reconnects: int = 0


@dataclasses.dataclass(frozen=True)
class _Epoch:
    index: int
    start_ns: int  # host time from which a driver may receive this boot's samples
    boot_s: float | None  # scan time of the boot; None: the clock of Faults itself


class ImuTwin:
    """A simulated IMU board on a pty. Use as a context manager or start()/close()."""

    def __init__(
        self,
        scan: SimulatedScan,
        faults: Faults | None = None,
        rate_hz: float = 200.0,
        protocol: str = "frame",
        *,
        link: str | os.PathLike | None = None,
        reboot_on_reconnect: bool = False,
        csv_crc: bool = False,
        banner: bool = True,
        log_size: int = 100_000,
    ):
        if protocol not in PROTOCOLS:
            raise ConfigError(f"unknown IMU twin protocol {protocol!r}: use one of {', '.join(PROTOCOLS)}")
        if not 0 < rate_hz <= 10_000:
            raise ConfigError(f"IMU twin rate must be in (0, 10000] Hz, got {rate_hz!r}")
        self.scan = scan
        self.faults = faults or Faults()
        self.protocol = protocol
        self.period_us = max(1, round(1e6 / rate_hz))
        self.rate_hz = 1e6 / self.period_us  # what the board really runs at
        self.reboot_on_reconnect = reboot_on_reconnect
        self.csv_crc = csv_crc
        self.banner = banner
        self._own_dir = None
        if link is None:
            self._own_dir = tempfile.mkdtemp(prefix="usdemo-imu-")
            link = os.path.join(self._own_dir, "imu")
        self.port = os.fspath(link)  # stable path for the driver; survives unplugs
        if not os.path.isdir(os.path.dirname(os.path.abspath(self.port))):
            raise ConfigError(f"the folder of the IMU twin link {self.port} does not exist: create it or choose another")
        if os.path.lexists(self.port) and not os.path.islink(self.port):
            raise ConfigError(f"{self.port} exists and is not a symlink: choose another link path for the IMU twin")
        self.pty_path: str | None = None
        self._master: int | None = None
        self._slave: int | None = None
        self._rng = self.faults.rng(_RNG_SALT)
        self._epochs: list[_Epoch] = []
        self._log: collections.OrderedDict[int, SentRecord] = collections.OrderedDict()
        self._log_size = log_size
        self._lock = threading.Lock()
        self._counts = TwinCounts()
        self._threads = DeviceThreads()
        self._stop = self._threads.halt
        self.error: BaseException | None = None  # what stopped the board thread, if anything

    # -- life cycle ----------------------------------------------------------------

    def start(self) -> "ImuTwin":
        if not self._threads.started:
            self._epochs.append(_Epoch(0, time.monotonic_ns(), None))
            self._plug()
            self._threads.start(("imu-twin", self._run_guarded))
        return self

    def close(self) -> None:
        self._threads.stop()
        self._unplug(count=False)
        if self._own_dir is not None:
            shutil.rmtree(self._own_dir, ignore_errors=True)
            self._own_dir = None
        if self.error is not None:
            raise RuntimeError(f"the IMU twin failed: {self.error!r}") from self.error

    def __enter__(self) -> "ImuTwin":
        return self.start()

    def __exit__(self, *exc: object) -> None:
        self.close()

    # -- the truth -----------------------------------------------------------------

    @property
    def counts(self) -> TwinCounts:
        with self._lock:
            return dataclasses.replace(self._counts)

    def records(self) -> list[SentRecord]:
        """Everything produced (the last ``log_size`` samples), in order."""
        with self._lock:
            return list(self._log.values())

    def true_ns(self, sample: Sample) -> int:
        """The true acquisition time of a sample a driver received from this twin."""
        epoch = self._epochs[0]
        for e in self._epochs:
            if e.start_ns <= sample.recv_ns:
                epoch = e
        wire = int(sample.device_t)
        # The clock wrapped an unknown number of times; the truth is shortly before receipt.
        estimate = self._device_us_at(epoch, sample.recv_ns)
        u = wire + round((estimate - wire) / DEVICE_CLOCK_WRAP) * DEVICE_CLOCK_WRAP
        return self._tick_true_ns(epoch, u)

    def truth(self, sample: Sample) -> SentRecord:
        """The record of what the board sent for a received sample."""
        t = self.true_ns(sample)
        with self._lock:
            return self._log[t]

    def _tick_true_ns(self, epoch: _Epoch, device_us: int) -> int:
        # One formula for writer and true_ns(), so the recovery is exact, not approximate.
        if epoch.boot_s is None:
            true_s = self.faults.true_time_s(device_us * 1e-6)
        else:
            true_s = epoch.boot_s + device_us * 1e-6 / (1.0 + self.faults.drift_ppm * 1e-6)
        return self.scan.t0_ns + round(true_s * 1e9)

    def _device_us_at(self, epoch: _Epoch, host_ns: int) -> float:
        true_s = (host_ns - self.scan.t0_ns) * 1e-9
        if epoch.boot_s is None:
            return self.faults.device_time_s(true_s) * 1e6
        return (true_s - epoch.boot_s) * (1.0 + self.faults.drift_ppm * 1e-6) * 1e6

    # -- the pty ---------------------------------------------------------------------

    def _plug(self) -> None:
        try:
            import fcntl
            import tty
        except ImportError:  # Windows: the core still imports this module, the twin can't run
            raise DeviceError("the IMU twin needs a POSIX pty (Linux or macOS)") from None
        master, slave = os.openpty()
        tty.setraw(slave)  # no echo, no line editing: the bytes pass as they are
        fcntl.fcntl(master, fcntl.F_SETFL, fcntl.fcntl(master, fcntl.F_GETFL) | os.O_NONBLOCK)
        self._master, self._slave = master, slave
        self.pty_path = os.ttyname(slave)
        tmp = f"{self.port}.{os.getpid()}.tmp"
        if os.path.lexists(tmp):
            os.unlink(tmp)
        os.symlink(self.pty_path, tmp)
        os.replace(tmp, self.port)  # atomic: a driver never sees a half-made link

    def _unplug(self, count: bool = True) -> None:
        if os.path.islink(self.port):
            os.unlink(self.port)
        for fd in (self._master, self._slave):  # master first: the reader then gets EIO
            if fd is not None:
                os.close(fd)
        self._master = self._slave = None
        self.pty_path = None
        if count:
            with self._lock:
                self._counts.disconnects += 1

    def _write(self, data: bytes) -> bool:
        if self._master is None:
            return False
        try:
            return os.write(self._master, data) == len(data)
        except BlockingIOError:
            return False

    # -- the board -------------------------------------------------------------------

    def _sleep_until(self, host_ns: int) -> bool:
        """False when asked to stop meanwhile."""
        while True:
            left = host_ns - time.monotonic_ns()
            if left <= 0:
                return not self._stop.is_set()
            if self._stop.wait(left * 1e-9):
                return False

    def _banner_bytes(self) -> bytes:
        return (
            f"usdemo IMU twin fw 1 (ICM-20948 DMP, {self.rate_hz:g} Hz, {self.protocol})\r\nready\r\n"
        ).encode("ascii")

    def _encode(self, seq: int, device_us: int, q: np.ndarray) -> tuple[bytes, np.ndarray]:
        if self.protocol == "csv":
            return encode_csv_line(seq, device_us, q, with_crc=self.csv_crc), q
        if self.protocol == "frame-q30":
            q = -q if q[0] < 0 else q  # the DMP form has no sign bit for w
            return encode_frame(seq, device_us, q, "q30"), q
        return encode_frame(seq, device_us, q, "float32"), q

    def _corrupt(self, data: bytes) -> bytes:
        b = bytearray(data)
        if self.protocol == "csv":
            # Line noise turns a digit into another: the CRC suffix (when on) catches it.
            end = b.find(b"*") if b.find(b"*") >= 0 else len(b)
            digits = [i for i in range(end) if 48 <= b[i] <= 57]
            i = digits[int(self._rng.integers(len(digits)))]
            b[i] = 48 + (b[i] - 48 + int(self._rng.integers(1, 10))) % 10
        else:
            i = int(self._rng.integers(len(SYNC), len(b)))
            b[i] ^= int(self._rng.integers(1, 256))
        return bytes(b)

    def _garbage(self) -> bytes:
        junk = self._rng.integers(0, 256, size=int(self._rng.integers(1, 25)), dtype=np.uint8).tobytes()
        if self._rng.random() < 0.3:  # a false sync with a plausible header tests the rescan
            junk += SYNC + bytes((1, int(self._rng.choice([18, 22]))))
        return junk

    def _probe_quat(self, true_ns: int) -> np.ndarray:
        q = np.asarray(self.scan.state_at_host(true_ns).quat_wxyz, dtype=np.float64).reshape(-1, 4)[0]
        return q / np.linalg.norm(q)

    def _run_guarded(self) -> None:
        try:
            self._run()
        except BaseException as e:  # a silent twin would look like a silent board
            self.error = e
            self._unplug(count=False)

    def _run(self) -> None:
        f = self.faults
        epoch = self._epochs[0]
        first = math.ceil(self._device_us_at(epoch, time.monotonic_ns()) / self.period_us)
        u = first * self.period_us
        seq = 0
        last_write = 0
        window = f.unplugged_window_ns(self.scan.t0_ns)
        unplug_ns = None if window is None else window[0]
        replug_ns = None
        if self.banner:
            self._write(self._banner_bytes())
        while not self._stop.is_set():
            t = self._tick_true_ns(epoch, u)
            if unplug_ns is not None and t >= unplug_ns:
                if not self._sleep_until(unplug_ns):
                    return
                self._unplug()
                replug_ns, unplug_ns = window[1], None
            if replug_ns is not None and (t >= replug_ns or self.reboot_on_reconnect):
                # A rebooting board is off while unplugged: nothing happens until replug.
                if not self._sleep_until(replug_ns):
                    return
                if self.reboot_on_reconnect:
                    epoch = _Epoch(epoch.index + 1, replug_ns, (replug_ns - self.scan.t0_ns) * 1e-9)
                    self._epochs.append(epoch)
                    u, seq = 0, 0
                    t = self._tick_true_ns(epoch, u)
                self._plug()
                with self._lock:
                    self._counts.reconnects += 1
                if self.reboot_on_reconnect and self.banner:
                    self._write(self._banner_bytes())
                replug_ns = None
            q = self._probe_quat(t)
            data, q = self._encode(seq, u, q)
            fate = "sent"
            if self._master is None:
                fate = "unplugged"
            elif self._rng.random() < f.loss_rate:
                fate = "lost"
            else:
                if self._rng.random() < f.crc_error_rate:
                    data, fate = self._corrupt(data), "corrupted"
                if self._rng.random() < f.garbage_rate:
                    data = self._garbage() + data
                    with self._lock:
                        self._counts.garbage_bursts += 1
            # A serial link keeps order: a sample never overtakes the one before it.
            write_at = max(t + round(f.delay_s(self._rng) * 1e9), last_write)
            if not self._sleep_until(write_at):
                return
            written = None
            if fate in ("sent", "corrupted"):
                last_write = write_at
                written = time.monotonic_ns()
                if not self._write(data):
                    fate, written = "busy", None
            self._record(SentRecord(seq % 65536, u % DEVICE_CLOCK_WRAP, t, q, fate, epoch.index, written))
            u += self.period_us
            seq += 1

    def _record(self, rec: SentRecord) -> None:
        with self._lock:
            c = self._counts
            c.produced += 1
            setattr(c, rec.fate, getattr(c, rec.fate) + 1)  # fates are TwinCounts fields
            self._log[rec.true_ns] = rec
            while len(self._log) > self._log_size:
                self._log.popitem(last=False)


def run_twin(
    scan: SimulatedScan,
    stop: threading.Event,
    *,
    faults: Faults | None = None,
    rate_hz: float = 200.0,
    protocol: str = "frame",
    link: str | None = None,
    reboot_on_reconnect: bool = False,
    csv_crc: bool = False,
    out=print,
) -> TwinCounts:
    """Run an IMU twin until ``stop`` is set (``usdemo simdev imu``); return its counts."""
    with ImuTwin(
        scan, faults, rate_hz, protocol, link=link, reboot_on_reconnect=reboot_on_reconnect, csv_crc=csv_crc
    ) as twin:
        out(
            f"IMU twin: {protocol} at {twin.rate_hz:g} Hz on {twin.port} (pty {twin.pty_path}); "
            f"open it with ImuSerial({twin.port!r}) or --imu {twin.port}"
        )
        while not stop.wait(0.5) and twin.error is None:
            pass
        counts = twin.counts
    out(
        f"IMU twin stopped: {counts.produced} samples produced, {counts.sent} sent, "
        f"{counts.lost + counts.busy + counts.unplugged} not delivered"
    )
    return counts
