"""The session form (who is scanned, by whom) and the Record / Stop / Marker controls."""

from __future__ import annotations

from PySide6.QtCore import Qt, Signal
from PySide6.QtGui import QKeySequence
from PySide6.QtWidgets import (QFormLayout, QGridLayout, QGroupBox, QHBoxLayout, QLabel, QLineEdit,
                               QPlainTextEdit, QPushButton, QVBoxLayout, QWidget)

from usdemo.gui.acquire.device_panel import COLOURS

SUBJECT_HINT = "pseudonym, never the patient's name"


def format_bytes(n: int) -> str:
    if n >= 10**9:
        return f"{n / 1e9:.1f} GB"
    return f"{n / 1e6:.1f} MB"


def format_elapsed(seconds: float) -> str:
    minutes, sec = divmod(max(seconds, 0.0), 60.0)
    return f"{int(minutes):02d}:{sec:04.1f}"


class SessionPanel(QWidget):
    record_clicked = Signal()
    stop_clicked = Signal()
    marker_clicked = Signal()

    def __init__(self, parent=None):
        super().__init__(parent)
        form_box = QGroupBox("Session")
        self.subject = QLineEdit()
        self.subject.setObjectName("subject")
        self.subject.setPlaceholderText("e.g. S01")
        self.subject.setToolTip(f"Subject: a {SUBJECT_HINT}. It names the file and is stored in it.")
        self.subject_hint = QLabel(f"<i>A {SUBJECT_HINT}. Required.</i>")
        self.subject_hint.setWordWrap(True)
        self.subject_hint.setStyleSheet("color:#555;")
        self.operator = QLineEdit()
        self.operator.setPlaceholderText("who scans")
        self.notes = QPlainTextEdit()
        self.notes.setPlaceholderText("notes (no patient names)")
        self.notes.setFixedHeight(54)
        form = QFormLayout(form_box)
        form.addRow("Subject", self.subject)
        form.addRow("", self.subject_hint)
        form.addRow("Operator", self.operator)
        form.addRow("Notes", self.notes)

        rec_box = QGroupBox("Recording")
        self.rec_label = QLabel("NOT RECORDING")
        self.rec_label.setAlignment(Qt.AlignCenter)
        self.rec_label.setMinimumHeight(34)
        self.record_button = QPushButton("●  Record")
        self.record_button.setObjectName("record")
        self.record_button.setMinimumHeight(40)
        self.record_button.setShortcut(QKeySequence("Ctrl+R"))
        self.record_button.setToolTip("start a new recording in the study (Ctrl+R)")
        self.record_button.setStyleSheet("QPushButton { font-size:12pt; font-weight:bold; color:#b00000; }"
                                         "QPushButton:disabled { color:#a0a0a0; }")
        self.stop_button = QPushButton("■  Stop")
        self.stop_button.setObjectName("stop")
        self.stop_button.setMinimumHeight(40)
        self.stop_button.setToolTip("stop and close the file (Ctrl+T)")
        self.stop_button.setShortcut(QKeySequence("Ctrl+T"))
        self.stop_button.setStyleSheet("QPushButton { font-size:12pt; font-weight:bold; }"
                                       "QPushButton:disabled { color:#a0a0a0; }")
        self.record_button.clicked.connect(self.record_clicked)
        self.stop_button.clicked.connect(self.stop_clicked)
        self.elapsed = QLabel("--:--.-")
        self.elapsed.setStyleSheet("font-size:16pt; font-family:'DejaVu Sans Mono',monospace;")
        self.size = QLabel("")
        self.free = QLabel("")
        self.file = QLabel("")
        self.file.setWordWrap(True)
        self.file.setTextInteractionFlags(Qt.TextSelectableByMouse)
        self.marker_text = QLineEdit()
        self.marker_text.setPlaceholderText("marker note (optional)")
        self.marker_button = QPushButton("Marker")
        self.marker_button.setObjectName("marker")
        self.marker_button.setShortcut(QKeySequence("Ctrl+M"))
        self.marker_button.setToolTip("write a marker event at this moment into the recording (Ctrl+M)")
        self.marker_button.clicked.connect(self.marker_clicked)
        self.marker_text.returnPressed.connect(self.marker_clicked)
        self.markers = QLabel("")
        self.last = QLabel("")
        self.last.setWordWrap(True)
        self.last.setStyleSheet("color:#333;")

        grid = QGridLayout(rec_box)
        grid.addWidget(self.rec_label, 0, 0, 1, 2)
        grid.addWidget(self.record_button, 1, 0)
        grid.addWidget(self.stop_button, 1, 1)
        grid.addWidget(self.elapsed, 2, 0, 1, 2, Qt.AlignCenter)
        grid.addWidget(QLabel("File size"), 3, 0)
        grid.addWidget(self.size, 3, 1)
        grid.addWidget(QLabel("Free disk"), 4, 0)
        grid.addWidget(self.free, 4, 1)
        grid.addWidget(self.file, 5, 0, 1, 2)
        marker_row = QHBoxLayout()
        marker_row.addWidget(self.marker_text, 1)
        marker_row.addWidget(self.marker_button)
        grid.addLayout(marker_row, 6, 0, 1, 2)
        grid.addWidget(self.markers, 7, 0, 1, 2)
        grid.addWidget(self.last, 8, 0, 1, 2)

        layout = QVBoxLayout(self)
        layout.setContentsMargins(0, 0, 0, 0)
        layout.addWidget(form_box)
        layout.addWidget(rec_box)
        layout.addStretch(1)
        self.state = ""
        self.set_state("unavailable")

    def values(self) -> tuple[str, str, str]:
        return self.subject.text(), self.operator.text(), self.notes.toPlainText()

    def flag_subject(self, flagged: bool) -> None:
        """Outline the subject field in red (empty when Record was pressed)."""
        self.subject.setStyleSheet(f"border:2px solid {COLOURS['bad']};" if flagged else "")
        if flagged:
            self.subject.setFocus()

    def set_state(self, state: str) -> None:
        """"unavailable" (no rig), "idle", "arming", "recording", "stopping"."""
        if state == self.state:
            return
        self.state = state
        on = state in ("arming", "recording", "stopping")
        self.record_button.setEnabled(state == "idle")
        self.stop_button.setEnabled(state in ("arming", "recording"))
        self.marker_button.setEnabled(state == "recording")
        self.marker_text.setEnabled(state == "recording")
        for field in (self.subject, self.operator):
            field.setReadOnly(on)
        self.notes.setReadOnly(on)
        text, style = {
            "unavailable": ("NO RIG RUNNING", f"background:{COLOURS['off']}; color:white;"),
            "idle": ("NOT RECORDING", "background:#e6e6e6; color:#333;"),
            "arming": ("STARTING…", f"background:{COLOURS['warn']}; color:black;"),
            "recording": ("●  RECORDING", f"background:{COLOURS['bad']}; color:white;"),
            "stopping": ("CLOSING THE FILE…", f"background:{COLOURS['warn']}; color:black;"),
        }[state]
        self.rec_label.setText(text)
        self.rec_label.setStyleSheet(f"{style} font-size:14pt; font-weight:bold; border-radius:4px;")
        if state == "arming":
            self.elapsed.setText("00:00.0")

    def show_status(self, rec, free_bytes: int, markers: int) -> None:
        """``rec``: the RecorderStatus while recording, else None."""
        self.free.setText(format_bytes(free_bytes) if free_bytes else "unknown")
        if rec is not None:
            self.elapsed.setText(format_elapsed(rec.elapsed_s))
            self.size.setText(format_bytes(rec.file_bytes))
            self.markers.setText(f"{markers} marker{'s' if markers != 1 else ''}" if markers else "")
        elif self.state in ("idle", "unavailable"):
            self.size.setText("—")

    def show_file(self, name: str) -> None:
        self.file.setText(name)

    def show_last(self, text: str) -> None:
        self.last.setText(text)
