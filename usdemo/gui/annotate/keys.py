"""The Annotate tab's keyboard: every key becomes one call on the annotation session.

Labelling is keyboard first, and works whichever part of the tab has focus (frame,
plots, timeline, list): an event filter takes the keys before those widgets (or the
window's menu shortcuts) can. Holding 1 or 0 while playing labels the frames played
until the key is released, as one action (one undo), every frame between press and
release included. The keyboard's auto-repeat of a held key is not a new press: events
marked ``isAutoRepeat()`` are ignored, and since X11 sends auto-repeat as release +
press pairs that Qt marks only when both are already queued, a release starts a short
grace period instead of ending the hold: a press of the same key within it carries the
same hold on. Only a release that no press follows ends it, at the frame it came on.
"""

from __future__ import annotations

from PySide6.QtCore import QEvent, QObject, Qt, QTimer

from usdemo.errors import UsdemoError

K = Qt.Key
M = Qt.KeyboardModifier
KEY_HELP = (
    "<b>1</b> / <b>0</b> good / unacceptable and step on · hold <b>1</b> / <b>0</b> while playing: label what plays · "
    "<b>Shift+← →</b> select a range · <b>← →</b> step (Ctrl: 10) · <b>PgUp PgDn</b> 1 s · <b>Space</b> play / pause · "
    "<b>[ ]</b> speed · <b>U</b> next unlabelled · <b>M</b> next marker · <b>Ctrl+Z</b> undo · <b>Ctrl+Shift+Z</b> redo · "
    "<b>Esc</b> clear selection · <b>Del</b> remove label"
)
LABEL_KEYS = {K.Key_1: 1, K.Key_0: 0}
NAVIGATION = {K.Key_Left, K.Key_Right, K.Key_Home, K.Key_End, K.Key_PageUp, K.Key_PageDown}
OTHER_KEYS = {K.Key_Space, K.Key_U, K.Key_M, K.Key_Z, K.Key_Y, K.Key_Escape, K.Key_Delete, K.Key_Backspace, K.Key_BracketLeft, K.Key_BracketRight}
NO_REPEAT = set(LABEL_KEYS) | {K.Key_Space}  # a held key must not toggle or label again and again
# A release followed within this time by a press of the same key is auto-repeat that Qt could
# not mark (X11 repeats at 25-30 Hz, i.e. every 33-40 ms); a person lifting and pressing a key
# again takes longer than this.
RELEASE_GRACE_MS = 120


def _modifiers(event) -> Qt.KeyboardModifier:
    return event.modifiers() & ~M.KeypadModifier


class KeyHandler(QObject):
    """Turns key events into calls on ``tab.session`` (and on the tab's player)."""

    def __init__(self, tab):
        super().__init__(tab)
        self.tab = tab
        self._held: int | None = None  # the Qt key holding a run, while one is held
        self._released_at: int | None = None  # the cursor when the held key came up (grace running)
        self._grace = QTimer(self)
        self._grace.setSingleShot(True)
        self._grace.setInterval(RELEASE_GRACE_MS)
        self._grace.timeout.connect(self._grace_over)

    def is_ours(self, event) -> bool:
        key, mods = event.key(), _modifiers(event)
        if key in LABEL_KEYS:
            return not mods & (M.ControlModifier | M.AltModifier | M.MetaModifier)
        if key in (K.Key_Z, K.Key_Y):
            return bool(mods & M.ControlModifier)
        return key in NAVIGATION or key in OTHER_KEYS

    def eventFilter(self, obj, event) -> bool:
        kind = event.type()
        if kind == QEvent.Type.ShortcutOverride and self.is_ours(event):
            event.accept()  # the key goes to us, not to a menu shortcut of the window
            return True
        if kind == QEvent.Type.KeyPress:
            return self.handle(event, pressed=True)
        if kind == QEvent.Type.KeyRelease:
            return self.handle(event, pressed=False)
        if kind == QEvent.Type.FocusOut:
            self.release_hold()  # the release would go to another widget, or nowhere
        return False

    def handle(self, event, pressed: bool) -> bool:
        if not self.is_ours(event):
            return False
        key = event.key()
        if event.isAutoRepeat() and key in NO_REPEAT:
            return True
        if pressed and self._released_at is not None and key != self._held:
            self.release_hold()  # another key: the release before it was a real one
        try:
            if key in LABEL_KEYS:
                self._label_key(key, pressed)
            elif pressed:
                self._press(key, _modifiers(event))
        except UsdemoError as exc:
            self.tab.say(str(exc), error=True)
        return True

    def release_hold(self) -> None:
        """End a held run now, saving it (focus lost, mode switched, tab closing)."""
        self._end_hold(self._released_at)

    def _end_hold(self, last: int | None) -> None:
        session = self.tab.session
        self._held = self._released_at = None
        self._grace.stop()
        if session is not None and session.pending is not None:
            try:
                session.end_hold(last)
            except UsdemoError as exc:
                self.tab.say(str(exc), error=True)

    def _grace_over(self) -> None:
        if self._held is not None and self._released_at is not None:
            self._end_hold(self._released_at)

    @property
    def holding(self) -> bool:
        return self._held is not None

    def _label_key(self, key: int, pressed: bool) -> None:
        if not pressed:
            if self._held == key and self._released_at is None:
                session = self.tab.session
                self._released_at = session.cursor if session is not None else None
                self._grace.start()
            return
        if self._held == key and self._released_at is not None:
            # The release just before was the keyboard's auto-repeat: the same hold goes on.
            self._grace.stop()
            self._released_at = None
            return
        if self._held is not None:
            self.release_hold()  # the other label key: the first run ends here
        session = self.tab.editable_session()
        if session is None:
            self.tab.say("type your name and open a recording first: labels are kept under your name", error=True)
            return
        value = LABEL_KEYS[key]
        if self.tab.player.playing:
            self.release_hold()
            session.begin_hold(value)
            self._held = key
        else:
            session.label(value)

    def _press(self, key: int, mods) -> None:
        tab, session = self.tab, self.tab.session
        if key == K.Key_BracketLeft or key == K.Key_BracketRight:
            tab.player.faster(key == K.Key_BracketRight)
            return
        if session is None:
            return
        shift = bool(mods & M.ShiftModifier)
        if key == K.Key_Space:
            tab.player.toggle()
        elif key in NAVIGATION or key in (K.Key_U, K.Key_M):
            tab.player.pause()
            if key == K.Key_U:
                tab.jump_to_next_open()
                return
            if key == K.Key_M:
                tab.jump_to_next_marker()
                return
            second = max(int(round(tab.player.frames_per_second)), 1)
            big = 10 if mods & M.ControlModifier else 1
            moves = {K.Key_Left: -big, K.Key_Right: big, K.Key_PageUp: -second, K.Key_PageDown: second}
            if key in moves:
                session.step(moves[key], extend=shift)
            else:
                session.go_to(0 if key == K.Key_Home else session.n_frames - 1, extend=shift)
        elif key == K.Key_Escape:
            session.clear_selection()
        elif session.labels.writable:  # without a journal yet there is nothing to undo or remove
            if key in (K.Key_Delete, K.Key_Backspace):
                session.clear()
            elif key == K.Key_Y or shift:
                session.redo()
            else:
                session.undo()
