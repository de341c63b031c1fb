"""Layout at the window's size (1280 x 800): nothing the user needs is off-screen, cut or covered."""

from __future__ import annotations

import shutil

from PySide6.QtWidgets import QApplication

from usdemo.gui.model.tab import ModelTab


def _settle():
    for _ in range(5):
        QApplication.processEvents()


def _tab(qtbot, study):
    tab = ModelTab(study)
    qtbot.addWidget(tab)
    tab.resize(1280, 770)  # the window's 800 less its menu and status bars
    tab.show()
    qtbot.waitExposed(tab)
    return tab


def test_compare_runs_shows_column_b_and_the_per_subject_table_all_its_rows(qtbot, study):
    shutil.copytree(study.runs_dir / "tiny", study.runs_dir / "net4-kfold-20261221-195355-2")  # a long name
    tab = _tab(qtbot, study)
    tab.show_view("runs")
    runs = tab.runs
    qtbot.waitUntil(lambda: runs.study_shown and not runs.reading, timeout=60_000)  # read off the GUI thread
    runs.side.setCurrentIndex(1)  # "Compare two runs"
    _settle()
    table = runs.compare_table
    right = table.columnViewportPosition(2) + table.columnWidth(2)
    assert 0 <= table.columnViewportPosition(2) and right <= table.viewport().width(), \
        f"column B ends at {right} px, the table shows {table.viewport().width()}"
    per = runs.detail.per_subject
    report = {"n": 30, "accuracy": 0.9, "per_subject": {f"SIM-0{k}": {"n": 10, "accuracy": 0.9} for k in (1, 2, 3, 4)}}
    runs.detail.show_report(report)
    _settle()
    last = per.rowCount() - 1
    assert per.rowCount() == 5  # four subjects and "all"
    assert per.rowViewportPosition(last) + per.rowHeight(last) <= per.viewport().height(), "a row is hidden"


def test_legends_are_beside_the_curves_not_over_them(qtbot, study):
    tab = _tab(qtbot, study)
    curves = tab.train.curves
    curves.set_history([{"epoch": e, "train_loss": 1 / e, "val_loss": 1.2 / e, "train_accuracy": 0.5 + e / 30,
                         "val_accuracy": 0.5 + e / 40} for e in range(1, 11)])
    _settle()
    for plot in (curves.loss_plot, curves.score_plot):
        box = plot.getPlotItem().getViewBox().sceneBoundingRect()
        legends = [item for item in plot.scene().items() if type(item).__name__ == "LegendItem"]
        assert legends
        for legend in legends:
            assert not legend.sceneBoundingRect().intersects(box), "a legend covers the plot's curves"
    assert curves.loss_plot.getPlotItem().getViewBox().viewRange()[0][1] >= 10  # x follows the epochs


def test_short_recordings_plot_seconds_and_progress_never_rounds_up_to_done(qtbot):
    from usdemo.gui.annotate.plots import SignalPlots
    from usdemo.gui.annotate.review import ReviewPanel
    from usdemo.gui.annotate.tab import percent_done

    plots = SignalPlots()
    qtbot.addWidget(plots)
    plots.resize(1200, 300)
    plots.show()
    plots.reset(0.45, [])  # a 5-frame recording, no force or pose
    _settle()
    for plot in (plots.force, plots.pose):
        for axis in ("left", "bottom"):
            assert "x0.001" not in plot.getAxis(axis).labelString()
    assert percent_done(696, 697) == 99 and percent_done(697, 697) == 100 and percent_done(0, 0) == 0
    panel = ReviewPanel()
    qtbot.addWidget(panel)
    panel._size_columns(3, 1700)
    need = panel.view.fontMetrics().horizontalAdvance("1610–1699")
    assert panel.view.horizontalHeader().sectionSize(0) > need, "review rows' frame ranges are cut"


def test_a_recording_with_empty_force_and_pose_says_so_over_its_plots(qtbot, study):
    from usdemo.gui.annotate.tab import AnnotateTab

    tab = AnnotateTab(study, annotator="ana", decoder="thread")
    qtbot.addWidget(tab)
    tab.resize(1280, 770)
    tab.show()
    assert tab.open_recording(study.recordings_dir / "EXT-01_import.h5")  # video only: ft and imu are empty
    assert tab.plots.notice.toPlainText() == "no force or pose stream in this recording"
    tab.shutdown()


def test_the_guide_views_plots_keep_their_units_even_empty(shown_guide_view):
    """No automatic "(x0.001)" rescaling on any plot of the Guide view: an empty plot showed one at +-400."""
    import pyqtgraph as pg

    view = shown_guide_view
    plots = view.findChildren(pg.PlotWidget)
    assert len(plots) >= 5
    for plot in plots:
        for axis in ("left", "bottom"):
            assert not plot.getAxis(axis).autoSIPrefix, (plot, axis)
