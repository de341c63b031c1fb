"""How alive a stream is, in the words and colours the Acquire tab shows (no Qt here).

A sonographer glances at one light per device, so each stream's live status is boiled
down to a level (ok / warn / bad / off), one capital word saying why, a plain line
("30 frames/s · none lost · delay 0.4 ms") and a short phrase for the one-line summary
over the cards ("video lost 7 frames"). The precise figures behind them (rates, both
loss counters, the clock's offset, drift and residual delay) go into ``figures``, which
the tab shows as the card's tooltip. The rules are here, away from the widgets, so they
are tested without a screen.

Losses are counted per *scope*: while a recording runs the counters are the recording's
own (they start at 0), otherwise the counters since the device connected. A change of
scope re-bases the counters and forgets the other scope's losses, so only a loss that is
new within one scope turns a light amber: stopping a recording that lost nothing never
looks like a burst of drops.
"""

from __future__ import annotations

import dataclasses
import time

from usdemo.acquire.acquisition import StreamStatus

STREAM_TITLES = {"video": "Video", "imu": "Probe pose (IMU)", "ft": "Force / torque"}
SHORT_NAMES = {"video": "video", "imu": "probe pose", "ft": "force sensor"}
UNITS = {"video": "frames", "imu": "pose readings", "ft": "force readings"}
RATE_UNITS = {"video": "frames/s", "imu": "readings/s", "ft": "readings/s"}

LOW_RATE = 0.9  # below this fraction of the nominal rate the stream is flagged
NO_DATA = 0.1  # below this fraction it is as good as stopped
DROP_MEMORY_S = 3.0  # a drop keeps the light amber this long, so a single one is noticed
STARTUP_S = 2.5  # the live rate needs this long after a (re)connect before it means anything
CLOCK_GRACE_S = 10.0  # clock fits settle within a few seconds; after this a bad clock is flagged

SESSION = ""  # the scope of the counters when no recording runs


@dataclasses.dataclass(frozen=True)
class Health:
    level: str  # "ok" (green), "warn" (amber), "bad" (red), "off" (grey: not started)
    word: str  # OK, DROPPING, LOW RATE, NO DATA, DISCONNECTED, NOT CONNECTED, CLOCK, STARTING
    detail: str  # the plain line under the card's title
    error: str = ""  # the device's last error, shown under the detail
    figures: str = ""  # the precise figures (rates, counters, clock): the card's tooltip
    summary: str = ""  # a short phrase for the line over the cards ("video lost 7 frames"); "" when fine


def format_offset_ms(offset_ms: float) -> str:
    """A clock offset readable at a glance: ms when small, seconds when it is a device's boot time."""
    if abs(offset_ms) < 1000.0:
        return f"{offset_ms:+.2f} ms"
    return f"{offset_ms / 1e3:+.3f} s"


def lost_words(name: str, lost: int, recording: bool) -> str:
    """"none lost", "lost 7 frames in this recording", "lost 1 pose reading since connected"."""
    if lost <= 0:
        return "none lost"
    unit = UNITS.get(name, "samples")
    if lost == 1:
        unit = unit[:-1]
    return f"lost {lost} {unit} " + ("in this recording" if recording else "since connected")


def detail_line(name: str, st: StreamStatus, recording: bool, clock_settling: bool = False) -> str:
    """The plain line of a card: rate, losses in the current scope, the timing's residual delay."""
    lost = st.dropped + st.queue_drops
    timing = "timing settling" if clock_settling else f"delay {st.clock_delay_ms:.1f} ms"
    rate = f"{st.rate_hz:.0f} {RATE_UNITS.get(name, 'samples/s')}"
    return f"{rate} · {lost_words(name, lost, recording)} · {timing}"


def figures_text(st: StreamStatus, recording: bool) -> str:
    """Every figure behind a card, for its tooltip."""
    scope = "this recording" if recording else "since connected"
    lines = [
        f"rate {st.rate_hz:.1f} Hz of {st.nominal_rate_hz:g} Hz nominal",
        f"lost ({scope}): {st.dropped} by the device or its link, {st.queue_drops} by the recorder",
        f"received {st.received}" + (f", written {st.written}" if recording else ""),
        f"clock offset {format_offset_ms(st.clock_offset_ms)}, drift {st.clock_drift_ppm:+.1f} ppm, "
        f"residual delay {st.clock_delay_ms:.2f} ms (median)" + ("" if st.clock_ok else ", not settled"),
    ]
    if st.gaps or st.crc_errors or st.reconnects:
        lines.append(f"gaps {st.gaps}, CRC errors {st.crc_errors}, reconnects {st.reconnects}")
    if st.source:
        lines.append(f"source: {st.source}")
    return "\n".join(lines)


class HealthTracker:
    """Turns successive StreamStatus snapshots of one stream into a Health.

    It remembers what a single snapshot cannot tell: when the loss counter last went up
    within the current scope and how long the stream has been connected.
    """

    def __init__(self, name: str):
        self.name = name
        self._scope: str | None = None
        self._lost = 0
        self._last_drop_s = -1e9
        self._queue = 0
        self._queue_dropping = False  # the last drop was the recorder's own (queue full), not upstream
        self._connected_since: float | None = None

    def reset(self) -> None:
        """The device was (re)opened: the rate and clock start afresh."""
        self._connected_since = None

    def update(self, st: StreamStatus | None, failed: str = "", now_s: float | None = None,
               scope: str = SESSION) -> Health:
        """``scope``: the recording whose counters ``st`` holds (its path), or SESSION."""
        now = time.monotonic() if now_s is None else now_s
        short = SHORT_NAMES.get(self.name, self.name)
        if st is None:
            self._connected_since = None
            if failed:
                return Health("bad", "NOT CONNECTED", "the device could not be opened", failed,
                              summary=f"{short} not connected")
            return Health("off", "OFF", "not started")
        lost = st.dropped + st.queue_drops
        if scope != self._scope:  # other counters (a recording began or ended): nothing new was lost
            self._scope = scope
            self._last_drop_s = -1e9  # and what was lost in the other scope is that scope's
        elif lost > self._lost:
            self._last_drop_s = now
            self._queue_dropping = st.queue_drops > self._queue
        self._queue = st.queue_drops
        self._lost = lost  # a reconnect restarts the device's counters: follow them down too
        recording = scope != SESSION
        figures = figures_text(st, recording)
        if not st.connected:
            self._connected_since = None
            return Health("bad", "DISCONNECTED", detail_line(self.name, st, recording),
                          st.last_error or "no data from the device", figures, f"{short} disconnected")
        if self._connected_since is None:
            self._connected_since = now
        up_s = now - self._connected_since
        settling = not st.clock_ok and up_s < CLOCK_GRACE_S
        detail = detail_line(self.name, st, recording, clock_settling=settling)
        nominal = st.nominal_rate_hz
        if up_s < STARTUP_S and st.rate_hz < LOW_RATE * nominal:
            return Health("ok", "STARTING", detail, st.last_error, figures)
        if nominal > 0 and st.rate_hz < NO_DATA * nominal:
            return Health("bad", "NO DATA", detail, st.last_error or "connected, but no samples arrive", figures,
                          f"{short} sends no data")
        if nominal > 0 and st.rate_hz < LOW_RATE * nominal:
            return Health("warn", "LOW RATE", detail, st.last_error, figures,
                          f"{short} slow ({st.rate_hz:.0f} of {nominal:g} a second)")
        if now - self._last_drop_s < DROP_MEMORY_S:
            why = ("the recorder fell behind: the disk or the CPU is too slow" if self._queue_dropping
                   else st.last_error or "the device or its link lost samples")
            unit = UNITS.get(self.name, "samples")
            return Health("warn", "DROPPING", detail, why, figures,
                          f"{short} lost {lost} {unit[:-1] if lost == 1 else unit}")
        if not st.clock_ok and not settling:
            return Health("warn", "CLOCK", detail, st.last_error or "the device clock cannot be mapped to the host clock",
                          figures, f"{short} timing uncertain")
        return Health("ok", "OK", detail, st.last_error, figures)


def overall(health: dict[str, Health]) -> tuple[str, str]:
    """The one line over the cards: (level, text), "all devices OK" when nothing needs a look."""
    if not health:
        return "off", "no devices"
    levels = [h.level for h in health.values()]
    if all(level == "off" for level in levels):
        words = {h.word for h in health.values()}
        return "off", "starting the devices…" if "STARTING" in words else "devices not started"
    if any(h.word == "NOT RUNNING" for h in health.values()):
        return "bad", "the rig did not start"
    worst = "bad" if "bad" in levels else ("warn" if "warn" in levels else "ok")
    if worst == "ok":
        starting = any(h.word == "STARTING" or h.level == "off" for h in health.values())
        return "ok", "devices starting…" if starting else "all devices OK"
    text = "; ".join(h.summary for h in health.values() if h.level in ("warn", "bad") and h.summary)
    return worst, text[:1].upper() + text[1:]
