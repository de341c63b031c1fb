"""How often the live preview redraws: 25 Hz, slower when the computer is too busy for it.

The preview shares the CPU (and Python's GIL) with the device readers and, on the
simulated rig, with the simulated devices themselves. When the GUI thread takes more
than its share, or a stream starts losing samples, the preview backs off, down to
10 Hz, and comes back once things are calm: the picture may stutter, the file must not.
No Qt here, so the rule is tested on its own.
"""

from __future__ import annotations

FAST_MS = 40  # 25 Hz
SLOW_MS = 100  # 10 Hz: still a live picture
CPU_BUDGET = 0.35  # of one core for the GUI thread, painting included
CALM_S = 5.0  # no drops for this long before the preview speeds up again


class PreviewPacer:
    def __init__(self, fast_ms: int = FAST_MS, slow_ms: int = SLOW_MS, budget: float = CPU_BUDGET):
        self.fast_ms, self.slow_ms, self.budget = fast_ms, slow_ms, budget
        self.period_ms = fast_ms
        self._last: tuple[float, float] | None = None  # (wall s, GUI-thread CPU s)
        self._lost = 0
        self._last_drop_s = -1e9
        self.reason = ""  # why the preview is slower than it could be ("" at full rate)

    def update(self, wall_s: float, cpu_s: float, lost: int, allowed_per_s: float = 1.0) -> int:
        """Feed the time, the GUI thread's CPU time and the total of samples lost; get the period.

        Losing more than ``allowed_per_s`` samples a second (over at least a second) counts
        as the rig suffering; a stray loss does not slow the picture down.
        """
        if self._last is None:
            self._last = (wall_s, cpu_s)
            self._lost = lost
            return self.period_ms
        span = wall_s - self._last[0]
        if span < 1.0:
            return self.period_ms  # judge over a second at least: single frames are noisy
        share = (cpu_s - self._last[1]) / span
        new_losses = max(0, lost - self._lost)  # a new recording restarts its counters: never negative
        self._last, self._lost = (wall_s, cpu_s), lost
        dropping = new_losses > allowed_per_s * span
        if new_losses:
            self._last_drop_s = wall_s
        if share > self.budget or dropping:
            self.period_ms = min(self.slow_ms, int(self.period_ms * 1.5))
            self.reason = "the video lost frames" if dropping else "the computer is busy"
        elif share < 0.6 * self.budget and wall_s - self._last_drop_s > CALM_S:
            self.period_ms = max(self.fast_ms, int(self.period_ms / 1.25))
            if self.period_ms == self.fast_ms:
                self.reason = ""
        return self.period_ms
