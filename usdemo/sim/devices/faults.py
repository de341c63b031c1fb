"""Fault injection settings shared by every simulated twin.

All rates are probabilities per sample (or per datagram / frame). A twin ignores the
faults that make no sense for its transport (e.g. CRC errors for UDP).
"""

from __future__ import annotations

import dataclasses

import numpy as np


@dataclasses.dataclass
class Faults:
    garbage_rate: float = 0.0  # chance of a burst of random bytes before a frame (serial)
    crc_error_rate: float = 0.0  # chance a frame's payload is corrupted (serial)
    loss_rate: float = 0.0  # chance a sample/datagram is lost
    duplicate_rate: float = 0.0  # chance a datagram is sent twice
    reorder_rate: float = 0.0  # chance a datagram is held back and sent after the next one
    disconnect_at_s: float | None = None  # scan time at which the device "unplugs"
    reconnect_after_s: float = 1.0  # how long it stays unplugged
    clock_offset_s: float = 0.0  # device clock minus true time at scan start
    drift_ppm: float = 0.0  # device clock runs fast by this many parts per million
    delay_min_ms: float = 0.0  # transport delay added to each sample: uniform in [min, max]
    delay_max_ms: float = 0.0
    seed: int = 0

    def unplugged_window_ns(self, t0_ns: int) -> tuple[int, int] | None:
        """[start, end) host times (ns) the device is unplugged, for a scan starting at
        ``t0_ns``; None when it never is. The one schedule every twin follows."""
        if self.disconnect_at_s is None:
            return None
        start = int(t0_ns) + round(self.disconnect_at_s * 1e9)
        return start, start + round(self.reconnect_after_s * 1e9)

    def unplugged_at(self, t_ns: int, t0_ns: int) -> bool:
        """Is the device unplugged at host time ``t_ns`` (scan started at ``t0_ns``)?"""
        window = self.unplugged_window_ns(t0_ns)
        return window is not None and window[0] <= t_ns < window[1]

    def rng(self, salt: int = 0) -> np.random.Generator:
        """A generator private to one twin (salt) so twins do not share draws."""
        return np.random.default_rng([self.seed, salt])

    def device_time_s(self, true_s: float | np.ndarray) -> float | np.ndarray:
        """The device's own clock reading at scan time ``true_s`` (seconds)."""
        return self.clock_offset_s + true_s * (1.0 + self.drift_ppm * 1e-6)

    def true_time_s(self, device_s: float | np.ndarray) -> float | np.ndarray:
        """Inverse of :meth:`device_time_s`."""
        return (device_s - self.clock_offset_s) / (1.0 + self.drift_ppm * 1e-6)

    def delay_s(self, rng: np.random.Generator, n: int | None = None) -> float | np.ndarray:
        if self.delay_max_ms <= 0.0:
            return 0.0 if n is None else np.zeros(n)
        return rng.uniform(self.delay_min_ms, self.delay_max_ms, size=n) * 1e-3
