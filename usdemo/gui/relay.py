"""From any thread to the GUI thread, without a thread ever emitting on an object that may be deleted.

A thread that finishes work for a view (a job's records, a look at the study folder, a
read) must hand the result to the GUI thread. Emitting a signal of the view's own QObject
from that thread races with the view's deletion in the GUI thread: PySide raises "Signal
source has been deleted" in the thread, or worse. :func:`call_in_gui` instead emits on one
relay object, made once in the GUI thread and never deleted; the call runs in the GUI
thread, in the order posted, and only while ``owner`` (the view or the worker) still exists.
"""

from __future__ import annotations

import threading
from typing import Any, Callable

import shiboken6
from PySide6.QtCore import QCoreApplication, QObject, Qt, Signal


class _Relay(QObject):
    called = Signal(object, object, object)  # (owner or None, function, args), from any thread

    def __init__(self):
        super().__init__()
        self.called.connect(self._call, Qt.QueuedConnection)

    def _call(self, owner, function, args) -> None:
        if owner is not None and not shiboken6.isValid(owner):
            return  # the view (or worker) was deleted meanwhile: nobody to tell
        function(*args)


_relay: _Relay | None = None
_made = threading.Lock()


def relay() -> _Relay:
    """The one relay; made (in the GUI thread) by the first object that posts, normally in its constructor."""
    global _relay
    with _made:
        if _relay is None:
            r = _Relay()
            app = QCoreApplication.instance()
            if app is not None and r.thread() is not app.thread():  # made off the GUI thread: it lives there anyway
                r.moveToThread(app.thread())
            _relay = r
    return _relay


def call_in_gui(owner: QObject | None, function: Callable[..., Any], *args) -> None:
    """Run ``function(*args)`` in the GUI thread, unless ``owner``'s Qt object has been deleted by then."""
    relay().called.emit(owner, function, args)
