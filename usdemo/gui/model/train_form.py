"""The training choices, with the paper's recipe as defaults and a line of help on each."""

from __future__ import annotations

from PySide6.QtWidgets import (
    QComboBox,
    QDoubleSpinBox,
    QFileDialog,
    QFormLayout,
    QHBoxLayout,
    QLineEdit,
    QPushButton,
    QSpinBox,
    QWidget,
)

from usdemo.model.ablation import MODEL_INPUTS, MODEL_TITLES
from usdemo.model.config import TrainConfig
from usdemo.model.network import BACKBONES, IMAGE_ONLY, VARIANTS

SPLITS = (("subject", "held-out subject"), ("kfold", "k-fold by subject (test subjects held out per fold)"))
OBJECTIVES = (("paper", "paper: image, pose, force -> the frame's label"),
              ("move", "move: image and state now, a move -> the label after it"),
              ("move-rank", "move-rank: move, and two moves of one image ranked"))
BACKBONE_HELP = {"vgg16": "VGG-16 as in the paper (224 px; slow on a CPU)",
                 "vgg16_bn": "VGG-16 with batch norm (224 px)",
                 "small": "VGG-16's layers at 1/8 of the channels (64 px): trains on a laptop CPU",
                 "medium": "VGG-16's layers at 1/4 of the channels (64 px): twice the small preset's width"}


class TrainForm(QWidget):
    def __init__(self, devices: list[str], parent=None):
        super().__init__(parent)
        d = TrainConfig()
        form = QFormLayout(self)
        self.split = QComboBox()
        for key, text in SPLITS:
            self.split.addItem(text, key)
        self.split.setToolTip("Frames of one scan are near copies: split by subject so validation is honest")
        self.val_subject = QComboBox()
        self.val_subject.setToolTip("The subject whose frames are only used for validation")
        self.folds = QSpinBox()
        self.folds.setRange(2, 50)
        self.folds.setValue(5)
        self.folds.setEnabled(False)
        self.folds.setToolTip("k: each fold's subjects are tested once; other subjects choose its checkpoint")
        self.split.currentIndexChanged.connect(self._split_changed)
        self.variant = QComboBox()
        for key in (*VARIANTS, IMAGE_ONLY):
            self.variant.addItem(f"{MODEL_TITLES[key]}: {MODEL_INPUTS[key]}", key)
        self.variant.setCurrentIndex(VARIANTS.index(d.variant))
        self.variant.setToolTip("S image, P probe pose, F contact force (Deng et al. 2021); Net4 is the paper's model")
        self.objective = QComboBox()
        for key, text in OBJECTIVES:
            self.objective.addItem(text, key)
        self.objective.setCurrentIndex([k for k, _ in OBJECTIVES].index(d.objective))
        self.objective.setToolTip("What the joint model learns. paper: Deng et al.'s, the label of (S, P, F). move: "
                                  "guidance's question, from the image and state now the label after a move within "
                                  "the bound, learned from pairs of frames of one recording (docs/model.md, Objectives)")
        self.variant.currentIndexChanged.connect(self._variant_changed)
        self.backbone = QComboBox()
        for key in BACKBONES:
            self.backbone.addItem(key, key)
            self.backbone.setItemData(self.backbone.count() - 1, BACKBONE_HELP.get(key, ""), 3)  # Qt.ToolTipRole
        self.image_size = QSpinBox()
        self.image_size.setRange(32, 512)
        self.image_size.setSingleStep(32)
        self.image_size.setToolTip("Input size in pixels (a multiple of 32: VGG pools five times)")
        self.backbone.currentIndexChanged.connect(self._backbone_changed)
        self.epochs = self._spin(0, 1000, d.epochs, "Joint epochs (image with pose and force); the paper trains 20")
        self.warm = self._spin(0, 1000, d.epochs, "Image-only epochs first (the paper's warm start); 0 skips it")
        self.lr = QDoubleSpinBox()
        self.lr.setDecimals(5)
        self.lr.setRange(1e-5, 1.0)
        self.lr.setSingleStep(1e-4)
        self.lr.setValue(d.lr)
        self.lr.setToolTip("SGD learning rate (paper: 0.001, momentum 0.9)")
        self.batch = self._spin(1, 1024, d.batch_size, "Samples per step (paper: 20); lower it if memory runs out")
        self.pretrained = QLineEdit()
        self.pretrained.setPlaceholderText("none: the encoder starts from random weights")
        self.pretrained.setToolTip("torchvision's VGG-16 ImageNet file (vgg16-397923af.pth); nothing is downloaded")
        choose = QPushButton("Choose…")
        choose.clicked.connect(self._choose_weights)
        row = QHBoxLayout()
        row.addWidget(self.pretrained, 1)
        row.addWidget(choose)
        self.device = QComboBox()
        for name in ["auto", *devices]:
            self.device.addItem(name, name)
        self.device.setToolTip("auto: a GPU when there is one, else the CPU")
        form.addRow("Split", self.split)
        form.addRow("Validation subject", self.val_subject)
        form.addRow("Folds", self.folds)
        form.addRow("Model", self.variant)
        form.addRow("Objective", self.objective)
        form.addRow("Backbone", self.backbone)
        form.addRow("Image size", self.image_size)
        form.addRow("Warm-start epochs", self.warm)
        form.addRow("Epochs", self.epochs)
        form.addRow("Learning rate", self.lr)
        form.addRow("Batch", self.batch)
        form.addRow("Pretrained weights", row)
        form.addRow("Device", self.device)
        self.set_backbone("small")

    def _spin(self, low: int, high: int, value: int, tip: str) -> QSpinBox:
        box = QSpinBox()
        box.setRange(low, high)
        box.setValue(value)
        box.setToolTip(tip)
        return box

    def _variant_changed(self) -> None:
        self.objective.setEnabled(self.variant.currentData() != IMAGE_ONLY)  # the image-only model has no branch

    def _split_changed(self) -> None:
        kfold = self.split.currentData() == "kfold"
        self.val_subject.setEnabled(not kfold)
        self.folds.setEnabled(kfold)

    def set_backbone(self, name: str) -> None:
        self.backbone.setCurrentIndex(list(BACKBONES).index(name))
        self._backbone_changed()

    def _backbone_changed(self) -> None:
        preset = BACKBONES[self.backbone.currentData()]
        self.image_size.setValue(preset.image_size)
        self.backbone.setToolTip(BACKBONE_HELP.get(preset.name, ""))

    def _choose_weights(self) -> None:
        path, _ = QFileDialog.getOpenFileName(self, "torchvision VGG-16 weights", "", "PyTorch weights (*.pth *.pt)")
        if path:
            self.pretrained.setText(path)

    def set_subjects(self, subjects: list[str]) -> None:
        keep = self.val_subject.currentText()
        self.val_subject.clear()
        self.val_subject.addItems(subjects)
        if keep in subjects:
            self.val_subject.setCurrentText(keep)
        elif subjects:
            self.val_subject.setCurrentIndex(len(subjects) - 1)

    @property
    def split_kind(self) -> str:
        return self.split.currentData()

    def config(self, data: list[str], out: str) -> TrainConfig:
        variant = self.variant.currentData()
        image_only = variant == IMAGE_ONLY
        warm = self.warm.value() if not image_only else max(1, self.warm.value() or self.epochs.value())
        return TrainConfig(
            data=data, out=out, variant=variant, backbone=self.backbone.currentData(),
            objective="paper" if image_only else self.objective.currentData(),
            image_size=self.image_size.value(), epochs=0 if image_only else self.epochs.value(),
            warm_start_epochs=warm, lr=self.lr.value(), batch_size=self.batch.value(),
            pretrained=self.pretrained.text().strip() or None, split="subject",
            val_subject=self.val_subject.currentText() or None, device=self.device.currentData(),
            num_workers=0, tensorboard=False,
        )
