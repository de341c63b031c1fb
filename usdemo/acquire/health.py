"""How alive a stream is, in the words and colours the Acquire tab shows (no Qt here).

A sonographer glances at one light per device, so each stream's live status is boiled
down to a level (ok / warn / bad / off), one capital word saying why, and a detail line
with the figures behind it. The rules are here, away from the widgets, so they are
tested without a screen.
"""

from __future__ import annotations

import dataclasses
import time

from usdemo.acquire.acquisition import StreamStatus

STREAM_TITLES = {"video": "Video", "imu": "Probe pose (IMU)", "ft": "Force / torque"}

LOW_RATE = 0.9  # below this fraction of the nominal rate the stream is flagged
NO_DATA = 0.1  # below this fraction it is as good as stopped
DROP_MEMORY_S = 3.0  # a drop keeps the light amber this long, so a single one is noticed
STARTUP_S = 2.5  # the live rate needs this long after a (re)connect before it means anything
CLOCK_GRACE_S = 10.0  # clock fits settle within a few seconds; after this a bad clock is flagged


@dataclasses.dataclass(frozen=True)
class Health:
    level: str  # "ok" (green), "warn" (amber), "bad" (red), "off" (grey: not started)
    word: str  # OK, DROPPING, LOW RATE, NO DATA, DISCONNECTED, NOT CONNECTED, CLOCK, STARTING
    detail: str  # rate, drops, clock
    error: str = ""  # the device's last error, shown under the detail


def format_offset_ms(offset_ms: float) -> str:
    """A clock offset readable at a glance: ms when small, seconds when it is a device's boot time."""
    if abs(offset_ms) < 1000.0:
        return f"{offset_ms:+.2f} ms"
    return f"{offset_ms / 1e3:+.3f} s"


def detail_line(st: StreamStatus, clock_settling: bool = False) -> str:
    lost = st.dropped + st.queue_drops
    clock = "clock settling" if clock_settling else f"clock {format_offset_ms(st.clock_offset_ms)}"
    if abs(st.clock_drift_ppm) >= 0.05 and not clock_settling:
        clock += f" ({st.clock_drift_ppm:+.1f} ppm)"
    return f"{st.rate_hz:6.1f} / {st.nominal_rate_hz:g} Hz   drops {lost}   {clock}"


class HealthTracker:
    """Turns successive StreamStatus snapshots of one stream into a Health.

    It remembers what a single snapshot cannot tell: when the drop counter last went up
    and how long the stream has been connected.
    """

    def __init__(self, name: str):
        self.name = name
        self._lost = 0
        self._last_drop_s = -1e9
        self._queue = 0
        self._queue_dropping = False  # the last drop was the recorder's own (queue full), not upstream
        self._connected_since: float | None = None

    def reset(self) -> None:
        """The device was (re)opened: the rate and clock start afresh."""
        self._connected_since = None

    def update(self, st: StreamStatus | None, failed: str = "", now_s: float | None = None) -> Health:
        now = time.monotonic() if now_s is None else now_s
        if st is None:
            self._connected_since = None
            if failed:
                return Health("bad", "NOT CONNECTED", "the device could not be opened", failed)
            return Health("off", "OFF", "not started")
        lost = st.dropped + st.queue_drops
        if lost > self._lost:
            self._last_drop_s = now
            self._queue_dropping = st.queue_drops > self._queue
        self._queue = st.queue_drops
        self._lost = lost  # a new recording restarts its counters: follow them down too
        if not st.connected:
            self._connected_since = None
            return Health("bad", "DISCONNECTED", detail_line(st), st.last_error or "no data from the device")
        if self._connected_since is None:
            self._connected_since = now
        up_s = now - self._connected_since
        settling = not st.clock_ok and up_s < CLOCK_GRACE_S
        detail = detail_line(st, clock_settling=settling)
        nominal = st.nominal_rate_hz
        if up_s < STARTUP_S and st.rate_hz < LOW_RATE * nominal:
            return Health("ok", "STARTING", detail, st.last_error)
        if nominal > 0 and st.rate_hz < NO_DATA * nominal:
            return Health("bad", "NO DATA", detail, st.last_error or "connected, but no samples arrive")
        if nominal > 0 and st.rate_hz < LOW_RATE * nominal:
            return Health("warn", "LOW RATE", detail, st.last_error)
        if now - self._last_drop_s < DROP_MEMORY_S:
            why = ("the recorder fell behind: the disk or the CPU is too slow" if self._queue_dropping
                   else st.last_error or "the device or its link lost samples")
            return Health("warn", "DROPPING", detail, why)
        if not st.clock_ok and not settling:
            return Health("warn", "CLOCK", detail, st.last_error or "the device clock cannot be mapped to the host clock")
        return Health("ok", "OK", detail, st.last_error)
