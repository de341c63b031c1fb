"""The background threads of a device driver or a simulated twin, started and stopped one way.

Every driver reads its device in a thread of its own and every twin produces in one (or
a few); each needs the same care: start once, one event that tells the loops to halt
(their sleeps wait on it, so a stop is prompt), join on stop, and never join the thread
that is calling. :class:`DeviceThreads` is that care, shared.
"""

from __future__ import annotations

import threading
from typing import Callable


class DeviceThreads:
    """Named daemon threads sharing one halt event."""

    def __init__(self) -> None:
        self.halt = threading.Event()
        self._threads: list[threading.Thread] = []

    @property
    def started(self) -> bool:
        """Started and not stopped since (the threads may have ended on their own)."""
        return bool(self._threads)

    @property
    def running(self) -> bool:
        return any(t.is_alive() for t in self._threads)

    def start(self, *loops: tuple[str, Callable[[], None]]) -> bool:
        """Start one thread per ``(name, target)``; False (and nothing started) if already started."""
        if self._threads:
            return False
        self.halt.clear()
        self._threads = [threading.Thread(target=target, name=name, daemon=True) for name, target in loops]
        for thread in self._threads:
            thread.start()
        return True

    def stop(self, timeout: float | None = None) -> bool:
        """Halt the loops and join them; True when every thread has ended."""
        return self.join(self.detach(), timeout)

    def detach(self) -> list[threading.Thread]:
        """Halt the loops and forget them (a new start may follow); join what this returns."""
        self.halt.set()
        threads, self._threads = self._threads, []
        return threads

    @staticmethod
    def join(threads: list[threading.Thread], timeout: float | None = None) -> bool:
        for thread in threads:
            if thread is not threading.current_thread():
                thread.join(timeout)
        return not any(t.is_alive() for t in threads)

    def wait(self, seconds: float) -> bool:
        """Sleep up to ``seconds``; True if a stop was asked meanwhile."""
        return self.halt.wait(seconds)
