"""One source of change per study: every view of the window hears of new recordings, labels, merges and
runs on one signal, whoever wrote them (this window, another window, `usdemo` in a terminal).

:class:`StudyHub` looks at the study folder (:func:`usdemo.study.folder_state`, stat calls only) in a
thread of its own every ``poll_ms`` and at once when a view says it wrote something (:meth:`announce`);
what differs from the last look is emitted as one :class:`StudyChange` in the GUI thread. A view
listens to ``changed`` and re-reads what it shows; no tab calls another tab to tell it news.
"""

from __future__ import annotations

import dataclasses
import logging
import threading
from pathlib import Path

from PySide6.QtCore import QObject, QTimer, Signal

from usdemo.gui.relay import call_in_gui, relay

from usdemo.study import Study, changed_kinds, folder_state

log = logging.getLogger(__name__)

POLL_MS = 1500  # how soon another process's writes are seen


@dataclasses.dataclass(frozen=True)
class StudyChange:
    kinds: frozenset[str]  # some of usdemo.study.CHANGE_KINDS
    added: tuple[Path, ...] = ()  # recordings that are new since the last look

    def __contains__(self, kind: str) -> bool:
        return kind in self.kinds

    def any(self, *kinds: str) -> bool:
        return bool(self.kinds.intersection(kinds))


class StudyHub(QObject):
    changed = Signal(object)  # a StudyChange, in the GUI thread


    def __init__(self, study: Study, poll_ms: int = POLL_MS, parent: QObject | None = None):
        super().__init__(parent)
        self.study = study
        self._state: dict | None = None  # the last look; None until the first one is back
        self._quiet: set[str] = set()  # kinds announced since the last look began: heard already
        self._looking = False
        self._again = False
        self._closed = False
        relay()  # made in the GUI thread before a looking thread posts through it
        self.timer = QTimer(self)
        self.timer.setInterval(poll_ms)
        self.timer.timeout.connect(self.look)
        self.timer.start()
        self.look()

    def set_study(self, study: Study) -> None:
        """Another study is shown: the next look is its first (the views re-read it when they switch)."""
        self.study, self._state, self._quiet = study, None, set()
        self.look()

    def announce(self, kind: str, path: str | Path | None = None) -> None:
        """A view of this window wrote ``kind`` (a recording at ``path``): every view hears it now."""
        added = (Path(path),) if kind == "recordings" and path else ()
        self._quiet.add(kind)
        self.changed.emit(StudyChange(frozenset({kind}), added))
        self.look()

    def look(self) -> None:
        """Compare the folder with the last look, off the GUI thread."""
        if self._closed:
            return
        if self._looking:
            self._again = True
            return
        self._looking, self._again = True, False
        study, quiet, self._quiet = self.study, self._quiet, set()

        def work():
            try:
                state = folder_state(study)
            except Exception:  # a folder that vanished: nothing to say this time
                log.exception("looking at the study folder failed")
                state = None
            call_in_gui(self, self._compare, study.root, (state, quiet))  # not if the window is gone meanwhile

        threading.Thread(target=work, name="usdemo-study-look", daemon=True).start()

    def _compare(self, root, looked) -> None:
        self._looking = False
        state, quiet = looked
        if self._closed:
            return
        if root == self.study.root and state is not None:
            before, self._state = self._state, state
            if before is not None:
                kinds = changed_kinds(before, state) - quiet
                if kinds:
                    old = {p for p, *_ in before["recordings"]}
                    added = tuple(Path(p) for p, *_ in state["recordings"] if p not in old)
                    self.changed.emit(StudyChange(frozenset(kinds), added))
        if self._again or root != self.study.root:
            self.look()

    def close(self) -> None:
        self._closed = True
        self.timer.stop()
