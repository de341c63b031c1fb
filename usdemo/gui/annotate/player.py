"""Playback for the Annotate tab: moves the cursor in recording time at a chosen speed.

Playback follows the frames' own timestamps (a recording with dropped frames plays
at its real pace). It never shows a frame that is not decoded yet: when decoding falls
behind, playback waits for it and carries on from there, so it slows down rather than
jumps over frames nobody saw, which matters when a held key labels what was played.
"""

from __future__ import annotations

import time

import numpy as np
from PySide6.QtCore import QObject, Qt, QTimer, Signal

SPEEDS = (0.25, 0.5, 1.0, 2.0, 4.0, 8.0)
MIN_TICK_MS, MAX_TICK_MS = 10, 40


class Player(QObject):
    """Drives a cursor through ``frame_t`` (s) while playing; the tab supplies the hooks."""

    playing_changed = Signal(bool)
    speed_changed = Signal(float)

    def __init__(self, parent=None):
        super().__init__(parent)
        self._timer = QTimer(self)
        self._timer.setTimerType(Qt.TimerType.PreciseTimer)
        self._timer.timeout.connect(self._tick)
        self._frame_t = np.zeros(1)
        self._cursor = lambda: 0
        self._go_to = lambda frame: None
        self._ready = lambda frame: True
        self._speed = 1.0
        self._period_ms = 1000.0 / 30
        self._clock = (0.0, 0.0)  # (wall time, recording time) playback started from
        self.stalls = 0

    def attach(self, frame_t: np.ndarray, cursor, go_to, ready) -> None:
        """Frame times, and how to read the cursor, move it and ask if a frame is decoded."""
        self.pause()
        self._frame_t = np.asarray(frame_t, dtype=np.float64)
        self._cursor, self._go_to, self._ready = cursor, go_to, ready
        period = float(np.median(np.diff(self._frame_t))) if self._frame_t.size > 1 else 1 / 30
        self._period_ms = max(period, 1e-3) * 1000.0
        self._set_interval()

    @property
    def playing(self) -> bool:
        return self._timer.isActive()

    @property
    def frames_per_second(self) -> float:
        return 1000.0 / self._period_ms

    @property
    def speed(self) -> float:
        return self._speed

    def set_speed(self, speed: float) -> None:
        speed = float(speed)
        if speed <= 0:
            raise ValueError("playback speed must be positive")
        if self.playing:
            self._restart_clock()
        self._speed = speed
        self._set_interval()
        self.speed_changed.emit(speed)

    def faster(self, up: bool) -> float:
        """The next preset speed up or down ([ and ] keys)."""
        later = [s for s in SPEEDS if (s > self._speed if up else s < self._speed)]
        if later:
            self.set_speed(later[0] if up else later[-1])
        return self._speed

    def play(self) -> None:
        if self.playing or self._frame_t.size < 2:
            return
        if self._cursor() >= self._frame_t.size - 1:
            self._go_to(0)  # playing from the last frame starts over
        self._restart_clock()
        self._timer.start()
        self.playing_changed.emit(True)

    def pause(self) -> None:
        if self.playing:
            self._timer.stop()
            self.playing_changed.emit(False)

    def toggle(self) -> None:
        self.pause() if self.playing else self.play()

    def _set_interval(self) -> None:
        interval = self._period_ms / self._speed
        self._timer.setInterval(int(min(max(interval, MIN_TICK_MS), MAX_TICK_MS)))

    def _restart_clock(self) -> None:
        cursor = min(max(self._cursor(), 0), self._frame_t.size - 1)
        self._clock = (time.monotonic(), float(self._frame_t[cursor]))

    def _tick(self) -> None:
        wall0, t0 = self._clock
        now = time.monotonic()
        target_t = t0 + (now - wall0) * self._speed
        last = self._frame_t.size - 1
        target = min(int(np.searchsorted(self._frame_t, target_t, side="right")) - 1, last)
        cursor = self._cursor()
        if target <= cursor:
            return
        frame = cursor
        while frame < target and self._ready(frame + 1):
            frame += 1
        if frame < target:
            # Decoding fell behind: go on from the last decoded frame, at the same speed.
            self.stalls += 1
            self._clock = (now, float(self._frame_t[frame]))
        if frame > cursor:
            self._go_to(frame)
        if frame >= last:
            self.pause()
