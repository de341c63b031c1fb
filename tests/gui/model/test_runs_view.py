"""The Runs view shows each run's pose/force sensitivity ratio: the figure, "flat" where guidance refuses it, "-" unknown."""

from __future__ import annotations

import json
import shutil

import pytest

from usdemo.gui.model.runs_view import COLUMNS, RunsView
from usdemo.model.sensitivity import FLAT_RATIO, describe


def _with_figure(study, name, figure):
    """A copy of the study's tiny run whose report.json holds ``figure`` (None: a run from before the figure)."""
    folder = study.runs_dir / name
    shutil.copytree(study.runs_dir / "tiny", folder)
    report = json.loads((folder / "report.json").read_text())
    if figure is None:
        report.pop("sensitivity", None)
    else:
        report["sensitivity"] = figure
    (folder / "report.json").write_text(json.dumps(report))


def test_the_runs_table_shows_the_pose_force_ratio_of_every_run(qtbot, study):
    trained = json.loads((study.runs_dir / "tiny" / "report.json").read_text())["sensitivity"]
    flat = dict(trained, sensitivity=0.001, spread=1.0, ratio=0.001)
    _with_figure(study, "flat", flat)
    _with_figure(study, "older", None)
    view = RunsView(study)
    qtbot.addWidget(view)
    qtbot.waitUntil(lambda: view.study_shown and not view.reading, timeout=60_000)  # read off the GUI thread
    column = COLUMNS.index("P/F ratio")
    rows = {view.table.item(r, 0).text(): r for r in range(view.table.rowCount())}
    assert set(rows) == {"tiny", "flat", "older"}

    cell = view.table.item(rows["tiny"], column)
    assert cell.text() == f"{trained['ratio']:.3g}" + (" flat" if trained["ratio"] < FLAT_RATIO else "")
    assert cell.toolTip() == describe(trained)
    cell = view.table.item(rows["flat"], column)
    assert cell.text() == "0.001 flat" and "guidance will refuse it" in cell.toolTip()
    assert cell.foreground().color().name() == "#b00020"
    cell = view.table.item(rows["older"], column)
    assert cell.text() == "-" and cell.toolTip() == "pose/force sensitivity: unknown"
    assert "guidance refuses it" in view.table.horizontalHeaderItem(column).toolTip()

    view.table.selectRow(rows["flat"])  # the opened run says the same in a sentence
    assert view.detail.sensitivity.text().startswith("Pose/force sensitivity: moving (P, F) within 10 deg, 3 N")
    assert "guidance will refuse it" in view.detail.sensitivity.text()
    assert "#b00020" in view.detail.sensitivity.styleSheet()
    view.table.selectRow(rows["older"])
    assert view.detail.sensitivity.text() == "Pose/force sensitivity: unknown"
    assert view.detail.sensitivity.styleSheet() == ""


@pytest.mark.parametrize(("figure", "text"), [({"ratio": 0.4, "flat": False}, "0.4"),
                                              ({"ratio": 0.0123, "flat": True}, "0.0123 flat"),
                                              ({"ratio": None, "flat": None}, "-"),
                                              ({"ratio": float("nan"), "flat": None}, "-")])
def test_the_ratio_cell(figure, text):
    from usdemo.gui.model.runs_view import ratio_cell

    assert ratio_cell(figure) == text
