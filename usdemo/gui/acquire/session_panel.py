"""The session form (who is scanned, by whom) and the Record / Stop / Marker controls.

After a recording the form is ready for the next subject: the operator stays, the
subject and the notes are cleared, and a button offers the same subject again, so one
Ctrl+R never records a new file under the previous pseudonym without being asked to.
While a recording runs the form is read-only, and looks it.
"""

from __future__ import annotations

from PySide6.QtCore import Qt, Signal
from PySide6.QtGui import QKeySequence
from PySide6.QtWidgets import (QFormLayout, QGridLayout, QGroupBox, QHBoxLayout, QLabel, QLineEdit,
                               QPlainTextEdit, QPushButton, QVBoxLayout, QWidget)

from usdemo.gui.acquire.device_panel import COLOURS

SUBJECT_HINT = "pseudonym, never the patient's name"
LOCKED_STYLE = "background:#e4e4e4; color:#505050;"  # a field that cannot change while recording


def format_bytes(n: int) -> str:
    if n >= 10**9:
        return f"{n / 1e9:.1f} GB"
    return f"{n / 1e6:.1f} MB"


def format_minutes(minutes: float | None) -> str:
    """Recording time the free disk holds: "about 95 min", "about 3 h 20 min", "under a minute"."""
    if minutes is None:
        return "known once a recording has run a few seconds"
    if minutes < 1.0:
        return "under a minute"
    if minutes < 120.0:
        return f"about {minutes:.0f} min"
    hours, rest = divmod(int(round(minutes)), 60)
    return f"about {hours} h {rest:02d} min"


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
        self.same_subject = QPushButton("")
        self.same_subject.setObjectName("same-subject")
        self.same_subject.setToolTip("record the subject of the last recording again")
        self.same_subject.clicked.connect(self._same_subject_clicked)
        self.same_subject.hide()
        self.previous_subject = ""
        self._flagged = False
        self.operator = QLineEdit()
        self.operator.setPlaceholderText("who scans")
        self.notes = QPlainTextEdit()
        self.notes.setPlaceholderText("notes (no patient names)")
        self.notes.setFixedHeight(54)
        form = QFormLayout(form_box)
        form.addRow("Subject", self.subject)
        form.addRow("", self.subject_hint)
        form.addRow("", self.same_subject)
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
        self.time_left = QLabel("")
        self.time_left.setWordWrap(True)
        self.time_left.setToolTip("how long a recording can run on the free disk space at the measured data rate")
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
        grid.addWidget(QLabel("Time left"), 5, 0)
        grid.addWidget(self.time_left, 5, 1)
        grid.addWidget(self.file, 6, 0, 1, 2)
        marker_row = QHBoxLayout()
        marker_row.addWidget(self.marker_text, 1)
        marker_row.addWidget(self.marker_button)
        grid.addLayout(marker_row, 7, 0, 1, 2)
        grid.addWidget(self.markers, 8, 0, 1, 2)
        grid.addWidget(self.last, 9, 0, 1, 2)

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
        self._flagged = flagged
        self._style_fields()
        if flagged:
            self.subject.setFocus()

    def _style_fields(self) -> None:
        locked = self.subject.isReadOnly()
        style = LOCKED_STYLE if locked else ""
        if self._flagged and not locked:
            style = f"border:2px solid {COLOURS['bad']};"
        self.subject.setStyleSheet(style)
        self.operator.setStyleSheet(LOCKED_STYLE if locked else "")
        self.notes.setStyleSheet(LOCKED_STYLE if locked else "")
        tip = "fixed while recording" if locked else ""
        self.subject.setToolTip(f"Subject: a {SUBJECT_HINT}. It names the file and is stored in it."
                                + (f" ({tip})" if tip else ""))
        self.operator.setToolTip(tip)
        self.notes.setToolTip(tip)

    def next_subject(self, previous: str) -> None:
        """A recording of ``previous`` was saved: clear the form for the next subject, keep the operator."""
        self.previous_subject = previous.strip()
        self.subject.clear()
        self.notes.clear()
        self.subject.setPlaceholderText("the next subject's pseudonym")
        if self.previous_subject:
            self.same_subject.setText(f"Same subject again ({self.previous_subject})")
            self.same_subject.show()

    def _same_subject_clicked(self) -> None:
        self.subject.setText(self.previous_subject)
        self.same_subject.hide()
        self.flag_subject(False)
        self.subject_filled()

    def subject_filled(self) -> None:
        """The subject field changed: the same-subject offer goes once a subject is typed."""
        if self.subject.text().strip():
            self.same_subject.hide()
        elif self.previous_subject and self.state == "idle":
            self.same_subject.show()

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
        self.same_subject.setEnabled(not on)
        self._style_fields()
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

    def show_status(self, rec, free_bytes: int, markers: int, minutes_left: float | None = None,
                    last_size: int | None = None) -> None:
        """``rec``: the RecorderStatus while recording, else None; ``minutes_left`` at the data rate."""
        self.free.setText(format_bytes(free_bytes) if free_bytes else "unknown")
        self.time_left.setText(format_minutes(minutes_left) if free_bytes else "unknown")
        if rec is not None:
            self.elapsed.setText(format_elapsed(rec.elapsed_s))
            self.size.setText(format_bytes(rec.file_bytes))
            self.markers.setText(f"{markers} marker{'s' if markers != 1 else ''}" if markers else "")
        elif self.state in ("idle", "unavailable"):
            self.size.setText("—" if last_size is None else f"last: {format_bytes(last_size)}")

    def show_file(self, name: str) -> None:
        self.file.setText(name)

    def show_last(self, text: str, details: str = "") -> None:
        self.last.setText(text)
        self.last.setToolTip(details)
