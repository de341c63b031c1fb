"""Reading the study for a view off the GUI thread: the GUI thread only paints.

A :class:`StudyReader` runs ``read(study)`` (the files: recordings, labels, run folders) in a
thread of its own and hands what it read to ``show(read)`` in the GUI thread. One read at a
time: requests that arrive while one runs are coalesced into one more read after it, of the
view's study then. What was read is shown only while the view still shows that study (the
same root): a view switched to another study meanwhile reads that one instead. A view that
closed the reader (:meth:`StudyReader.close`) or was deleted hears nothing more.

The reading threads hand over through usdemo.gui.relay (one object made once in the GUI thread
and never deleted), not a signal of the view: a view deleted during a read cannot leave a thread
emitting on a deleted object.
"""

from __future__ import annotations

import logging
import threading
from pathlib import Path
from typing import Any, Callable

import shiboken6
from PySide6.QtCore import QObject

from usdemo.errors import UsdemoError, describe
from usdemo.gui.relay import call_in_gui, relay

log = logging.getLogger(__name__)


class ReadsTheStudy:
    """What a view that reads its study with a :class:`StudyReader` says of it. The view has ``self.reader``,
    ``self.study``, ``self.shown_root`` (the root of the study it last showed) and a ``refresh()`` that asks
    for a read."""

    @property
    def reading(self) -> bool:
        """A read of the study is running (what it read is shown when it ends)."""
        return self.reader.reading

    @property
    def study_shown(self) -> bool:
        """What the view shows is of its study: the first read of it is in."""
        return self.shown_root is not None and self.shown_root == Path(self.study.root)

    def set_study(self, study) -> None:
        self.study = study
        self.refresh()


def same_study(a, b) -> bool:
    """Whether two studies are the same folder (a Study opened twice is still one study)."""
    return a is not None and b is not None and Path(a.root) == Path(b.root)


class StudyReader:
    """Reads ``current()``'s study with ``read`` off the GUI thread; then ``show(read)`` or ``failed(text)`` in it.

    ``owner`` is the view: once its Qt object is deleted nothing is delivered. ``read`` must not touch
    a widget (it runs in another thread); ``show`` and ``failed`` run in the GUI thread.
    """

    def __init__(self, owner: QObject, current: Callable[[], Any], read: Callable[[Any], Any],
                 show: Callable[[Any], None], failed: Callable[[str], None] | None = None, name: str = "study reading"):
        relay()  # made in the GUI thread (views are made there) before a reading thread posts through it
        self._owner, self._current, self._read, self._show, self._failed = owner, current, read, show, failed
        self.name = name
        self._token: object | None = None  # the read whose outcome is awaited; None: none
        self._again = False  # a request came during that read: read once more after it
        self.reads = 0  # reads started (coalesced requests count once)

    @property
    def reading(self) -> bool:
        """A read is running (its outcome will be shown), or one more is due after it."""
        return self._token is not None or self._again

    def request(self) -> None:
        """Read the study (the view's study when the read starts); during a read, once more after it."""
        if self._token is not None:
            self._again = True
            return
        self._start()

    def close(self) -> None:
        """Hear nothing more of the read running (the view closed); a later :meth:`request` reads again."""
        self._token, self._again = None, False

    def _start(self) -> None:
        self._again = False
        study = self._current()
        token = self._token = object()
        self.reads += 1
        threading.Thread(target=_run, args=(self, token, study), name=f"usdemo-{self.name}", daemon=True).start()

    def _arrived(self, token, study, outcome) -> None:
        if token is not self._token:  # closed meanwhile (or a read from before a close)
            return
        self._token = None
        if not shiboken6.isValid(self._owner):
            self._again = False
            return
        again = self._again  # kept while showing: the view still says a read is due
        if same_study(study, self._current()):
            read, error = outcome
            if error is None:
                self._show(read)
            elif self._failed is not None:
                self._failed(error)
        else:
            again = True  # the view moved to another study meanwhile: that one is read now
        self._again = False
        if again:
            self.request()


def _run(reader: StudyReader, token, study) -> None:
    try:
        outcome = (reader._read(study), None)
    except Exception as exc:  # the view says it in a line; a bug's traceback goes to the log
        if not isinstance(exc, UsdemoError):
            log.error("the %s failed", reader.name, exc_info=exc)
        outcome = (None, describe(exc))
    call_in_gui(None, reader._arrived, token, study, outcome)  # _arrived checks the owner itself
