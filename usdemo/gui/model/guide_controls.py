"""The guide view's row of choices: run, recording, sampler, N, seed; step / play; live and OpenIGTLink."""

from __future__ import annotations

from PySide6.QtWidgets import QCheckBox, QComboBox, QDoubleSpinBox, QHBoxLayout, QLabel, QPushButton, QSpinBox, QVBoxLayout, QWidget

from usdemo.guide.samplers import SAMPLERS

SAMPLER_HELP = ("paper: Monte Carlo over the training demonstrations; cem: cross-entropy method; gmm: a mixture "
                "fitted to the demonstrations; random: one uniform move (baseline); uniform: best of N uniform")


class GuideControls(QWidget):
    def __init__(self, parent=None):
        super().__init__(parent)
        self.run, self.recording = QComboBox(), QComboBox()
        self.run.setToolTip("A trained run of this study (its best.pt)")
        self.sampler = QComboBox()
        self.sampler.addItems(list(SAMPLERS))
        self.sampler.setCurrentText("cem")
        self.sampler.setToolTip(SAMPLER_HELP)
        self.n = QSpinBox()
        self.n.setRange(1, 100000)
        self.n.setValue(1000)
        self.n.setToolTip("Candidates scored per decision (the paper: 1000)")
        self.seed = QSpinBox()
        self.seed.setRange(0, 2**31 - 1)
        self.seed.setToolTip("Same run, frame and seed: the same proposal as `usdemo guide --seed` "
                             "(frame k here is `--frames k-1` there: the command line counts from 0)")
        self.load = QPushButton("Open")
        self.back, self.forward = QPushButton("◀ step"), QPushButton("step ▶")
        self.play = QPushButton("Play")
        self.play.setCheckable(True)
        self.stride = QSpinBox()
        self.stride.setRange(1, 1000)
        self.stride.setValue(1)
        self.stride.setToolTip("Frames per step")
        self.live = QPushButton("Live on the rig")
        self.live.setCheckable(True)
        self.live.setToolTip("Decide on the Acquire tab's live frames (recording there goes on untouched)")
        self.rate = QDoubleSpinBox()
        self.rate.setRange(0.5, 30.0)
        self.rate.setValue(10.0)
        self.rate.setSuffix(" Hz")
        self.rate.setToolTip("At most this many live decisions a second")
        self.igtl = QCheckBox("send over OpenIGTLink")
        self.igtl.setToolTip("Serve each proposal (TRANSFORM ProbeTarget, STRING GuideQuality) on this machine only")
        self.port = QSpinBox()
        self.port.setRange(0, 65535)
        self.port.setValue(18945)
        self.port.setToolTip("TCP port (0 picks a free one)")
        top, bottom = QHBoxLayout(), QHBoxLayout()
        for label, w in (("Run", self.run), ("Recording", self.recording), ("Sampler", self.sampler), ("N", self.n),
                         ("Seed", self.seed)):
            top.addWidget(QLabel(label))
            top.addWidget(w, 2 if w in (self.run, self.recording) else 0)
        top.addWidget(self.load)
        for w in (self.back, self.forward, QLabel("stride"), self.stride, self.play):
            bottom.addWidget(w)
        bottom.addStretch(1)
        for w in (self.live, self.rate, self.igtl, QLabel("port"), self.port):
            bottom.addWidget(w)
        layout = QVBoxLayout(self)
        layout.setContentsMargins(0, 0, 0, 0)
        layout.addLayout(top)
        layout.addLayout(bottom)

    def set_choices(self, runs: list[str], recordings: list[str]) -> None:
        for box, names in ((self.run, runs), (self.recording, recordings)):
            keep = box.currentText()
            box.clear()
            box.addItems(names)
            if keep in names:
                box.setCurrentText(keep)
