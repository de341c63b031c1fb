"""One status light per device, a plain line over them all, and a reconnect button per device.

The cards speak plainly ("30 frames/s · none lost · delay 0.4 ms"); the precise figures
(both loss counters, the clock's offset, drift and residual delay) are each card's tooltip.
"""

from __future__ import annotations

from PySide6.QtCore import Qt, Signal
from PySide6.QtGui import QFont, QFontMetrics
from PySide6.QtWidgets import QFrame, QGridLayout, QHBoxLayout, QLabel, QPushButton, QSizePolicy, QVBoxLayout, QWidget

from usdemo.acquire.health import STREAM_TITLES, Health, overall

COLOURS = {"ok": "#1e9e3a", "warn": "#e8a000", "bad": "#d62828", "off": "#9aa0a6"}
WORDS = ("OK", "DROPPING", "LOW RATE", "NO DATA", "DISCONNECTED", "NOT CONNECTED", "CLOCK", "STARTING", "OFF")


def _mono() -> QFont:
    font = QFont("DejaVu Sans Mono")
    font.setStyleHint(QFont.Monospace)
    return font


class StatusLight(QLabel):
    """A round light; the word next to it repeats its meaning for anyone who cannot tell the colours."""

    def __init__(self, diameter: int = 22, parent=None):
        super().__init__(parent)
        self.diameter = diameter
        self.setFixedSize(diameter, diameter)
        self.level = ""
        self.set_level("off")

    def set_level(self, level: str) -> None:
        if level == self.level:
            return
        self.level = level
        self.setStyleSheet(f"background:{COLOURS[level]}; border-radius:{self.diameter // 2}px;"
                           "border:1px solid rgba(0,0,0,90);")


class DeviceRow(QFrame):
    """A device's card: light, name, state word, rate/drops/clock, last error, reconnect."""

    reconnect_requested = Signal(str)

    def __init__(self, name: str, parent=None):
        super().__init__(parent)
        self.name = name
        self.setObjectName(f"device-{name}")
        self.setFrameShape(QFrame.StyledPanel)
        self.light = StatusLight()
        self.title = QLabel(STREAM_TITLES.get(name, name))
        self.title.setStyleSheet("font-weight:bold; font-size:11pt;")
        self.title.setSizePolicy(QSizePolicy.Ignored, QSizePolicy.Preferred)  # a narrow card clips the title,
        self.title.setMinimumWidth(60)
        self.word = QLabel("OFF")  # never the word
        self.word.setStyleSheet("font-weight:bold; font-size:11pt;")
        self.word.setAlignment(Qt.AlignRight | Qt.AlignVCenter)
        # Room for the longest word, whatever the card shows now: "LOW RATE" is never cut to "LO".
        bold = self.word.font()
        bold.setBold(True)
        bold.setPointSize(11)
        self.word.setFixedWidth(max(QFontMetrics(bold).horizontalAdvance(w) for w in WORDS) + 6)
        self.detail = QLabel("")
        self.detail.setStyleSheet("font-family:'DejaVu Sans Mono',monospace;")
        self.detail.setWordWrap(True)  # "delay 9.1 ms" goes onto a second line rather than off the card
        self.detail.setSizePolicy(QSizePolicy.Ignored, QSizePolicy.Fixed)  # a long line never widens the card
        self.error = QLabel("")
        self.error.setWordWrap(True)
        self.error.setSizePolicy(QSizePolicy.Ignored, QSizePolicy.Fixed)
        self.error.setStyleSheet(f"color:{COLOURS['bad']};")
        # Fixed heights: a message coming or going never changes the card's height, so nothing below it
        # (the Session form) moves under the pointer.
        self.detail.setFixedHeight(2 * QFontMetrics(_mono()).lineSpacing() + 2)
        self.error.setFixedHeight(2 * self.error.fontMetrics().lineSpacing() + 2)
        self.button = QPushButton("Reconnect")
        self.button.setToolTip("close and reopen this device (not during a recording)")
        self.button.clicked.connect(lambda: self.reconnect_requested.emit(self.name))

        head = QHBoxLayout()
        head.addWidget(self.light)
        head.addWidget(self.title, 1)
        head.addWidget(self.word)
        body = QVBoxLayout(self)
        body.setContentsMargins(8, 6, 8, 6)
        body.setSpacing(3)
        body.addLayout(head)
        body.addWidget(self.detail)
        foot = QHBoxLayout()
        foot.addWidget(self.error, 1)
        foot.addWidget(self.button, 0, Qt.AlignRight | Qt.AlignBottom)
        body.addLayout(foot)
        self.health = Health("", "", "")  # nothing shown yet: the first show_health draws everything
        self.show_health(Health("off", "OFF", ""))

    def show_health(self, health: Health) -> None:
        if health == self.health:
            return
        if health.level != self.health.level:  # a style sheet change re-polishes the widget: only when needed
            self.light.set_level(health.level)
            self.word.setStyleSheet(f"font-weight:bold; font-size:11pt; color:{COLOURS[health.level]};")
        self.health = health
        self.word.setText(health.word)
        self.detail.setText(health.detail)
        # The text follows the light: a past error beside a green light is said as past, in grey.
        past = health.level in ("ok", "off") and bool(health.error)
        self.error.setText(f"earlier: {health.error}" if past else health.error)
        self.error.setToolTip(health.error)
        colour = "#666" if past else COLOURS["warn" if health.level == "warn" else "bad"]
        if self.error.property("colour") != colour:
            self.error.setProperty("colour", colour)
            self.error.setStyleSheet(f"color:{colour};")
        self.setToolTip(f"{STREAM_TITLES.get(self.name, self.name)}\n{health.figures}" if health.figures else "")
        self.button.setText("Connect" if health.word == "NOT CONNECTED" else "Reconnect")


class DevicePanel(QWidget):
    """The devices of the rig side by side, where the eye falls first."""

    reconnect_requested = Signal(str)

    def __init__(self, parent=None):
        super().__init__(parent)
        self.rows: dict[str, DeviceRow] = {}
        self.summary = QLabel("")  # the line over the cards: the tab places it, beside its messages
        self.summary.setObjectName("devices-summary")
        self.summary.setToolTip("hover a device for its figures: rate, losses, clock")
        self.summary_level = ""
        self.grid = QGridLayout(self)
        self.grid.setContentsMargins(0, 0, 0, 0)

    def set_streams(self, names) -> None:
        for row in self.rows.values():
            row.setParent(None)
            row.deleteLater()
        self.rows = {}
        for col, name in enumerate(names):
            row = DeviceRow(name)
            row.reconnect_requested.connect(self.reconnect_requested)
            self.grid.addWidget(row, 0, col)
            self.grid.setColumnStretch(col, 1)  # the cards share the width equally
            self.rows[name] = row

    def show_health(self, health: dict[str, Health]) -> None:
        for name, h in health.items():
            if name in self.rows:
                self.rows[name].show_health(h)
        level, text = overall({n: h for n, h in health.items() if n in self.rows})
        if level != self.summary_level:
            self.summary_level = level
            colour = "#555" if level == "off" else COLOURS[level]
            mark = {"ok": "✔ ", "warn": "▲ ", "bad": "✖ "}.get(level, "")
            self.summary.setProperty("mark", mark)
            self.summary.setStyleSheet(f"font-weight:bold; font-size:11pt; color:{colour};")
        self.summary.setText(f"{self.summary.property('mark') or ''}{text}")

    def set_buttons_enabled(self, enabled: bool) -> None:
        for row in self.rows.values():
            row.button.setEnabled(enabled)
