"""The Model tab: what a user can do with the quality model of this study, in plain words.

Training, evaluation and the ablation run from a terminal today (``usdemo train``,
``usdemo evaluate``, ``usdemo ablate``); the tab names the commands for the open study,
so they can be copied as they are, and says where the labels they need come from.
"""

from __future__ import annotations

import shlex

from PySide6.QtCore import Qt, Signal
from PySide6.QtWidgets import QLabel, QVBoxLayout, QWidget

from usdemo.study import Study


def model_commands(study: Study) -> list[tuple[str, str]]:
    """(what it does, the command) for the open study."""
    root = shlex.quote(str(study.root))
    run = shlex.quote(str(study.runs_dir / "quality"))
    return [
        ("Train the quality model on this study's labelled recordings (one subject is held out for validation):",
         f"usdemo train {root} --out {run}"),
        ("Score the trained model on labelled recordings, overall and per subject:",
         f"usdemo evaluate {run}/best.pt {root}"),
        ("Compare the four networks of the paper (image with pose, force, both), several runs each:",
         f"usdemo ablate {root} --out {shlex.quote(str(study.runs_dir / 'ablation'))}"),
    ]


class ModelTab(QWidget):
    message = Signal(str, str)  # (level, text) for the window's status bar

    def __init__(self, study: Study, parent=None):
        super().__init__(parent)
        self.text = QLabel()
        self.text.setAlignment(Qt.AlignCenter)
        self.text.setWordWrap(True)
        self.text.setTextInteractionFlags(Qt.TextSelectableByMouse)
        self.text.setStyleSheet("font-size:13pt; color:#444; padding:40px;")
        layout = QVBoxLayout(self)
        layout.addWidget(self.text)
        self.set_study(study)

    def set_study(self, study: Study) -> None:
        self.study = study
        lines = ["<b>Model</b>: the image-quality model learns from the frames labelled in the Annotate tab "
                 "(merged labels of every annotator). Run it from a terminal:", ""]
        for what, command in model_commands(study):
            lines += [what, f"<code>{command}</code>", ""]
        self.text.setText("<br>".join(lines))

    def recording_added(self, path: str) -> None:
        """Nothing to redraw: the commands take the whole study."""

    def shutdown(self) -> bool:
        return True
