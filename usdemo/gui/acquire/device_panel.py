"""One status light per device, with its live figures and a reconnect button."""

from __future__ import annotations

from PySide6.QtCore import Qt, Signal
from PySide6.QtWidgets import QFrame, QGridLayout, QHBoxLayout, QLabel, QPushButton, QVBoxLayout, QWidget

from usdemo.acquire.health import STREAM_TITLES, Health

COLOURS = {"ok": "#1e9e3a", "warn": "#e8a000", "bad": "#d62828", "off": "#9aa0a6"}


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
        self.word = QLabel("OFF")
        self.word.setStyleSheet("font-weight:bold; font-size:11pt;")
        self.detail = QLabel("")
        self.detail.setStyleSheet("font-family:'DejaVu Sans Mono',monospace;")
        self.error = QLabel("")
        self.error.setWordWrap(True)
        self.error.setStyleSheet(f"color:{COLOURS['bad']};")
        self.button = QPushButton("Reconnect")
        self.button.setToolTip("close and reopen this device (not during a recording)")
        self.button.clicked.connect(lambda: self.reconnect_requested.emit(self.name))

        head = QHBoxLayout()
        head.addWidget(self.light)
        head.addWidget(self.title)
        head.addStretch(1)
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
        self.error.setText(health.error)
        self.button.setText("Connect" if health.word == "NOT CONNECTED" else "Reconnect")


class DevicePanel(QWidget):
    """The devices of the rig side by side, where the eye falls first."""

    reconnect_requested = Signal(str)

    def __init__(self, parent=None):
        super().__init__(parent)
        self.rows: dict[str, DeviceRow] = {}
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
            self.rows[name] = row

    def show_health(self, health: dict[str, Health]) -> None:
        for name, h in health.items():
            if name in self.rows:
                self.rows[name].show_health(h)

    def set_buttons_enabled(self, enabled: bool) -> None:
        for row in self.rows.values():
            row.button.setEnabled(enabled)
