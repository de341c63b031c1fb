"""The widgets of the Annotate tab and how they are laid out (Qt Designer's setupUi, by hand).

Top: who (picked from the study's roster), which recording, review mode, speed, play. Then the frame (as large as the
window allows) over the force and pose plots, the timeline and the progress bar; the
disagreements panel at the right in review mode; a message line and the keys at the
bottom. Every widget that can take the focus hands its keys to the tab's key handler.
"""

from __future__ import annotations


import pyqtgraph as pg
from PySide6.QtCore import Qt
from PySide6.QtWidgets import (
    QCheckBox, QComboBox, QHBoxLayout, QLabel, QProgressBar, QPushButton, QSizePolicy, QSplitter, QVBoxLayout, QWidget,
)  # fmt: skip

from usdemo.gui.annotate.keys import KEY_HELP
from usdemo.gui.annotate.player import SPEEDS
from usdemo.gui.annotate.plots import SignalPlots
from usdemo.gui.annotate.review import ReviewPanel
from usdemo.gui.annotate.timeline import LabelTimeline
from usdemo.gui.annotate.frame_image import FrameImageItem


def setup_ui(tab) -> None:
    """Create the tab's widgets as attributes of ``tab`` and connect them to it."""
    # Names are picked from the study's roster; typing one is checked against it (a study
    # without a roster takes any valid name). The line edit is the combo box's own.
    tab.name_box = QComboBox()
    tab.name_box.setEditable(True)
    tab.name_box.setInsertPolicy(QComboBox.InsertPolicy.NoInsert)
    tab.name_box.setMinimumContentsLength(12)
    tab.name_box.setToolTip("who you are: your labels are kept under this name, apart from everyone else's")
    tab.name_edit = tab.name_box.lineEdit()
    tab.name_edit.textEdited.connect(tab._name_typed)
    tab.name_edit.returnPressed.connect(lambda: tab.set_annotator(tab.name_edit.text()))
    tab.name_box.activated.connect(lambda i: tab.set_annotator(tab.name_box.itemText(i)))
    tab.add_button = QPushButton("Add…")
    tab.add_button.setToolTip("put a person on the study's roster, as annotator (votes) or adjudicator (decides, does not vote)")
    tab.add_button.clicked.connect(tab._add_dialog)
    tab.recording_box = QComboBox()
    tab.recording_box.setMinimumContentsLength(28)
    tab.recording_box.activated.connect(tab._recording_chosen)
    open_button = QPushButton("Open…")
    open_button.clicked.connect(tab._open_dialog)
    tab.next_button = QPushButton("Next unfinished")
    tab.next_button.setToolTip("open the next recording in the study you have not finished labelling")
    tab.next_button.clicked.connect(tab.open_next_unfinished)
    tab.review_box = QCheckBox("Review mode")
    tab.review_box.setToolTip("show everyone's labels and the disagreements; 1 / 0 then record your decisions as adjudicator")
    tab.review_box.toggled.connect(tab.set_review_mode)
    tab.speed_box = QComboBox()
    for speed in SPEEDS:
        tab.speed_box.addItem(f"{speed:g}×", speed)
    tab.speed_box.setCurrentIndex(SPEEDS.index(1.0))
    tab.speed_box.setToolTip("playback speed ([ and ] change it)")
    tab.speed_box.currentIndexChanged.connect(lambda i: tab.player.set_speed(tab.speed_box.itemData(i)))
    tab.player.speed_changed.connect(tab._speed_changed)
    tab.play_button = QPushButton("▶ Play")
    tab.play_button.setToolTip("play / pause (Space)")
    tab.play_button.clicked.connect(lambda: (tab.player.toggle(), tab.frame_view.setFocus()))
    tab.player.playing_changed.connect(lambda on: tab.play_button.setText("❚❚ Pause" if on else "▶ Play"))

    bar = QHBoxLayout()
    for widget in (QLabel("Annotator"), tab.name_box, tab.add_button, QLabel("Recording"), tab.recording_box, open_button, tab.next_button):
        bar.addWidget(widget)
    bar.addStretch(1)
    for widget in (tab.review_box, QLabel("Speed"), tab.speed_box, tab.play_button):
        bar.addWidget(widget)

    # Fixed sizes: a label whose text changes at every step must not re-lay out the tab
    # (Qt skips the layout pass only for a widget fixed in both width and height), and
    # plain text: a rich-text label lays out a document and is painted twice per change.
    tab.frame_number = QLabel("frame 999999")  # as wide as the longest text (4.6 h at 60 frames/s)
    tab.frame_number.setStyleSheet("font-size: 15px; font-weight: bold;")
    tab.frame_time = QLabel("/ 999999  ·  9999.99 s")
    tab.frame_time.setStyleSheet("font-size: 15px;")
    for label in (tab.frame_number, tab.frame_time):
        label.setTextFormat(Qt.TextFormat.PlainText)
        label.setFixedSize(label.sizeHint())
        label.setText("")
    tab.frame_number.setAlignment(Qt.AlignmentFlag.AlignRight | Qt.AlignmentFlag.AlignVCenter)  # beside the time
    tab.badge = QLabel("not labelled")
    tab.badge.setTextFormat(Qt.TextFormat.PlainText)
    tab.badge.setAlignment(Qt.AlignmentFlag.AlignCenter)
    tab.badge.setStyleSheet("QLabel { font-weight: bold; padding: 3px 10px; }")
    tab.badge.setFixedSize(230, tab.badge.sizeHint().height())
    tab.badge.setStyleSheet("")
    tab.badge.setText("")
    tab.detail = QLabel("")
    tab.detail.setTextFormat(Qt.TextFormat.PlainText)
    tab.detail.setFixedHeight(tab.detail.sizeHint().height())
    # Ignored: a long selection or vote line must not widen the left side (the review panel
    # at the right would shrink each time a row is picked).
    tab.detail.setSizePolicy(QSizePolicy.Policy.Ignored, QSizePolicy.Policy.Preferred)
    head = QHBoxLayout()
    head.addWidget(tab.frame_number)
    head.addWidget(tab.frame_time)
    head.addWidget(tab.detail, 1)
    head.addWidget(tab.badge)

    tab.frame_view = pg.GraphicsView()
    tab.frame_view.setBackground("k")
    tab.frame_view.setFocusPolicy(Qt.FocusPolicy.StrongFocus)
    tab.frame_box = pg.ViewBox(lockAspect=True, invertY=True, enableMenu=False)
    tab.frame_view.setCentralItem(tab.frame_box)
    tab.image = FrameImageItem(axisOrder="row-major")
    tab.frame_box.addItem(tab.image)
    tab.plots = SignalPlots()
    tab.plots.window_wanted.connect(lambda t0, t1: tab.cache and tab.cache.request_window(t0, t1))
    tab.plots.cursor_dragged.connect(tab._plot_dragged)
    tab.timeline = LabelTimeline()
    tab.timeline.frame_picked.connect(lambda frame, extend: tab.session and tab.session.go_to(frame, extend=extend))
    tab.progress = QProgressBar()
    tab.progress.setTextVisible(True)
    tab.progress.setMaximumHeight(18)
    tab.message_label = QLabel("")
    tab.message_label.setWordWrap(True)
    help_line = QLabel(KEY_HELP)
    help_line.setStyleSheet("color: #666;")
    help_line.setWordWrap(True)

    tab.review_panel = ReviewPanel()
    tab.review_panel.run_activated.connect(tab._select_run)
    tab.review_panel.save_requested.connect(tab.save_merged)
    tab.review_panel.hide()

    split = QSplitter(Qt.Orientation.Vertical)
    frame_area = QWidget()
    frame_layout = QVBoxLayout(frame_area)
    frame_layout.setContentsMargins(0, 0, 0, 0)
    frame_layout.addLayout(head)
    frame_layout.addWidget(tab.frame_view, 1)
    split.addWidget(frame_area)
    split.addWidget(tab.plots)
    split.setStretchFactor(0, 3)
    split.setStretchFactor(1, 2)
    split.setChildrenCollapsible(False)  # the plots stop at a readable height (their minimum)
    split.setSizes([480, 320])
    tab.plot_split = split
    left = QWidget()
    left_layout = QVBoxLayout(left)
    left_layout.setContentsMargins(0, 0, 0, 0)
    left_layout.addWidget(split, 1)
    left_layout.addWidget(tab.timeline)
    left_layout.addWidget(tab.progress)
    tab.sides = QSplitter(Qt.Orientation.Horizontal)
    tab.sides.addWidget(left)
    tab.sides.addWidget(tab.review_panel)
    tab.sides.setStretchFactor(0, 3)
    tab.sides.setStretchFactor(1, 1)
    tab.sides.setChildrenCollapsible(False)

    layout = QVBoxLayout(tab)
    layout.addLayout(bar)
    layout.addWidget(tab.sides, 1)
    layout.addWidget(tab.message_label)
    layout.addWidget(help_line)
    tab.setFocusPolicy(Qt.FocusPolicy.StrongFocus)
    for widget in (tab.frame_view, tab.plots, tab.timeline, tab.review_panel.view, tab.progress):
        widget.installEventFilter(tab.keys)
    tab.installEventFilter(tab.keys)
