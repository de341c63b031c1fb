"""Per-epoch training curves (pyqtgraph): loss, and train/validation accuracy, balanced accuracy, ROC-AUC."""

from __future__ import annotations

import math

import numpy as np
import pyqtgraph as pg
from PySide6.QtCore import Qt
from PySide6.QtWidgets import QVBoxLayout, QWidget

LOSS = (("train_loss", "train loss", "#1f77b4"), ("val_loss", "validation loss", "#d62728"))
SCORES = (("train_accuracy", "train accuracy", "#1f77b4"), ("val_accuracy", "validation accuracy", "#d62728"),
          ("val_balanced_accuracy", "validation balanced accuracy", "#2ca02c"), ("val_roc_auc", "validation ROC-AUC", "#9467bd"))


def _column(rows: list[dict], key: str) -> np.ndarray:
    out = []
    for r in rows:
        v = r.get(key)
        out.append(float(v) if isinstance(v, (int, float)) and math.isfinite(v) else np.nan)
    return np.asarray(out, dtype=float)


class CurvesView(QWidget):
    """Two plots over the epoch number; items made once, fed whole arrays on every epoch."""

    def __init__(self, parent=None):
        super().__init__(parent)
        layout = QVBoxLayout(self)
        layout.setContentsMargins(0, 0, 0, 0)
        self.loss_plot = pg.PlotWidget(title="Loss per epoch")
        self.score_plot = pg.PlotWidget(title="Accuracy, balanced accuracy and ROC-AUC per epoch")
        self.curves: dict[str, pg.PlotDataItem] = {}
        self.legends: list[pg.LegendItem] = []
        for plot, series in ((self.loss_plot, LOSS), (self.score_plot, SCORES)):
            plot.setBackground("w")
            plot.showGrid(x=True, y=True, alpha=0.3)
            plot.setLabel("bottom", "epoch")
            for axis in ("left", "bottom"):
                plot.getAxis(axis).enableAutoSIPrefix(False)
            # The legend sits under the plot, in a row of its own: never over a curve, wherever the curves go.
            legend = pg.LegendItem(colCount=2)  # two a row: the legend never asks the plot for more width
            plot.getPlotItem().layout.addItem(legend, 4, 1)
            self.legends.append(legend)
            for key, name, colour in series:
                self.curves[key] = plot.plot([], [], pen=pg.mkPen(colour, width=2),
                                             symbol="o", symbolSize=5, symbolBrush=colour)
                legend.addItem(self.curves[key], name)
            layout.addWidget(plot)
        self.score_plot.setYRange(0.0, 1.0)
        self.stage_line = pg.InfiniteLine(angle=90, pen=pg.mkPen("#888", style=Qt.DashLine))
        self.stage_line.setVisible(False)
        self.loss_plot.addItem(self.stage_line)
        self.rows: list[dict] = []
        self.set_history([])

    def set_history(self, rows: list[dict], title: str = "") -> None:
        self.rows = list(rows)
        x = _column(self.rows, "global_epoch")
        if len(x) and np.isnan(x).any():
            x = np.arange(1, len(self.rows) + 1, dtype=float)
        for plot in (self.loss_plot, self.score_plot):
            if self.rows:
                plot.enableAutoRange(axis="x")
            else:
                plot.setXRange(1, 2)  # no epoch yet: epochs from 1, not 0.1 ... 0.9
        for key, item in self.curves.items():
            y = _column(self.rows, key)
            keep = np.isfinite(y)
            item.setData(x[keep], y[keep])
        stages = [r.get("stage") for r in self.rows]
        joint = [i for i, s in enumerate(stages) if s == "joint"]
        warm = [i for i, s in enumerate(stages) if s == "warm"]
        self.stage_line.setVisible(bool(joint and warm))
        if joint and warm:
            self.stage_line.setValue(x[joint[0]] - 0.5)
        if title:
            self.loss_plot.setTitle(f"Loss per epoch — {title}")

    def add_epoch(self, row: dict) -> None:
        self.set_history(self.rows + [row])

    def points(self, key: str) -> int:
        return len(self.curves[key].getData()[0] if self.curves[key].getData()[0] is not None else [])
