"""The Runs and Guide views read the study (HDF5 recordings, label files, run folders, evaluations) off the GUI
thread: the view says it is reading until the first read is in, a request during a read is coalesced into one more
read after it, and a view switched to another study or closed meanwhile never shows the stale read."""

from __future__ import annotations

import json
import sys
import threading

import pytest

from usdemo.gui.model import guide_view
from usdemo.gui.model.guide_view import GuideView
from usdemo.gui.model.runs_view import RunsView
from usdemo.model import runs as core
from usdemo.study import Study

TIMEOUT_MS = 60_000


def _from_train_view() -> bool:
    frame = sys._getframe(2)
    while frame is not None:
        if frame.f_code.co_filename.endswith("train_view.py"):
            return True
        frame = frame.f_back
    return False


class Reads:
    """Every read of the study's files the Runs and Guide views make: (what, whether on the GUI thread). Off the
    GUI thread, recordings are read only once ``gate`` is set, so a test sees the view while its read runs. (The
    Train view's own reads are left out: it reads once on the GUI thread when made, as before.)"""

    def __init__(self, monkeypatch):
        self.calls: list[tuple[str, bool]] = []
        self.gate = threading.Event()
        self.done = threading.Event()  # a read of the recordings has returned
        self.real_statuses = core.recording_statuses
        real_runs, real_evaluations = core.list_runs, core.RunSummary.evaluations

        def note(what) -> bool:
            main = threading.current_thread() is threading.main_thread()
            if not _from_train_view():
                self.calls.append((what, main))
            return main

        def recording_statuses(study):
            if not note("recording_statuses"):
                assert self.gate.wait(30), "the test never let the read go on"
            try:
                return self.real_statuses(study)
            finally:
                self.done.set()

        def list_runs(runs_dir):
            note("list_runs")
            return real_runs(runs_dir)

        def evaluations(run):
            note("evaluations")
            return real_evaluations(run)

        monkeypatch.setattr(core, "recording_statuses", recording_statuses)
        monkeypatch.setattr(core, "list_runs", list_runs)
        monkeypatch.setattr(core.RunSummary, "evaluations", evaluations)

    def on_gui_thread(self) -> list[str]:
        return [what for what, main in self.calls if main]

    def count(self, what: str) -> int:
        return sum(1 for name, _ in self.calls if name == what)


@pytest.fixture
def reads(monkeypatch):
    return Reads(monkeypatch)


def _evaluation(study) -> dict:
    """An evaluation of the tiny run kept in its evaluations folder, as `usdemo evaluate` writes one."""
    report = {"evaluated": ["SIM-02_scan.h5"], "n": 10, "accuracy": 0.7, "balanced_accuracy": 0.65,
              "confusion": [[3, 1], [2, 4]], "per_subject": {"SIM-02": {"n": 10, "accuracy": 0.7}}}
    folder = study.runs_dir / "tiny" / core.EVALUATIONS
    folder.mkdir(exist_ok=True)
    (folder / "eval-20260101-000000.json").write_text(json.dumps(report))
    return report


def _shown(monkeypatch, cls, what):
    """What each read the view showed: ``what(view, read)`` per :meth:`_show_read`."""
    shown = []
    real = cls._show_read

    def show(self, read):
        shown.append(what(self, read))
        real(self, read)

    monkeypatch.setattr(cls, "_show_read", show)
    return shown


def test_the_runs_view_reads_the_study_off_the_gui_thread(qtbot, study, reads):
    report = _evaluation(study)
    view = RunsView(study)
    qtbot.addWidget(view)
    # While the first read runs the view says so, instead of an empty table.
    assert view.reading and not view.study_shown
    assert view.pages.currentWidget() is view.reading_label and view.reading_label.text() == "reading the study…"
    assert view.table.rowCount() == 0 and view.recordings.count() == 0 and view.selected() is None
    view.refresh()  # two requests during the read: one more read after it
    view.refresh()
    assert view.reading and view.reader.reads == 1
    reads.gate.set()
    qtbot.waitUntil(lambda: view.study_shown and not view.reading, timeout=TIMEOUT_MS)
    assert view.reader.reads == 2 and reads.count("recording_statuses") == 2
    assert reads.count("list_runs") == 2 and reads.count("evaluations") >= 2
    assert reads.on_gui_thread() == [], f"read on the GUI thread: {reads.on_gui_thread()}"

    assert view.pages.currentWidget() is view.content and view.read_note.text() == ""
    assert [view.table.item(r, 0).text() for r in range(view.table.rowCount())] == ["tiny"]
    usable = [s for s in reads.real_statuses(study) if s.usable]
    assert usable and [view.recordings.item(i).text() for i in range(view.recordings.count())] == \
        [f"{s.path.name} ({s.subject})" for s in usable]
    # The tiny run is open with its newest evaluation, read with the rest.
    assert view.selected().name == "tiny"
    assert view.detail.source.text().startswith("Evaluated on SIM-02_scan.h5")
    assert [[int(view.detail.confusion.item(r, c).text()) for c in range(2)] for r in range(2)] == report["confusion"]
    calls = len(reads.calls)
    view.table.selectRow(0)  # opening a run reads nothing
    view._open_selected()
    assert len(reads.calls) == calls


def test_a_runs_view_switched_to_another_study_during_a_read_shows_only_that_one(qtbot, study, tmp_path, reads,
                                                                                monkeypatch):
    shown = _shown(monkeypatch, RunsView, lambda view, read: (view.study.root, [r.name for r in read.runs]))
    view = RunsView(study)
    qtbot.addWidget(view)
    other = Study.open(tmp_path / "other")
    view.set_study(other)  # while the first study is read
    assert view.pages.currentWidget() is view.reading_label and view.reading
    reads.gate.set()
    qtbot.waitUntil(lambda: view.study_shown and not view.reading, timeout=TIMEOUT_MS)
    assert shown == [(other.root, [])]  # the first study's read was not shown
    assert view.table.rowCount() == 0 and view.recordings.count() == 0
    assert view.shown_root == other.root and reads.on_gui_thread() == []


def test_a_closed_runs_view_ignores_the_read_it_started(qtbot, study, reads, monkeypatch):
    shown = _shown(monkeypatch, RunsView, lambda view, read: [r.name for r in read.runs])
    view = RunsView(study)
    qtbot.addWidget(view)
    view.show()
    view.close()
    assert not view.reading
    reads.gate.set()
    qtbot.waitUntil(reads.done.is_set, timeout=TIMEOUT_MS)
    qtbot.wait(300)  # the read's end reaches the GUI thread
    assert shown == [] and view.table.rowCount() == 0 and not view.study_shown


def test_the_guide_view_reads_the_study_off_the_gui_thread(qtbot, study, tmp_path, reads):
    view = GuideView(study)
    qtbot.addWidget(view)
    c = view.controls
    assert view.reading and not view.study_shown
    assert view.notice.text() == guide_view.READING and c.run.count() == 0 and c.recording.count() == 0
    assert not view.load() and view.notice.text() == guide_view.READING  # nothing to open yet, and it says why
    view.refresh()  # a request during the read: one more read after it
    reads.gate.set()
    qtbot.waitUntil(lambda: view.study_shown and not view.reading, timeout=TIMEOUT_MS)
    assert view.reader.reads == 2 and reads.count("recording_statuses") == 2 and reads.count("list_runs") == 2
    assert reads.on_gui_thread() == [], f"read on the GUI thread: {reads.on_gui_thread()}"

    statuses = [s for s in reads.real_statuses(study) if s.source != "unreadable"]
    expected = [s.path for s in statuses if s.usable] + [s.path for s in statuses if not s.usable]
    assert [r.name for r in view.runs] == ["tiny"] and view.recordings == expected
    assert [c.run.itemText(i) for i in range(c.run.count())] == ["tiny"]
    assert [c.recording.itemText(i) for i in range(c.recording.count())] == [p.name for p in expected]
    assert view.notice.text() == ""

    other = Study.open(tmp_path / "other")  # another study: nothing of this one is offered while it is read
    view.set_study(other)
    assert view.runs == [] and c.run.count() == 0 and view.notice.text() == guide_view.READING
    qtbot.waitUntil(lambda: view.study_shown and not view.reading, timeout=TIMEOUT_MS)
    assert view.runs == [] and view.recordings == [] and view.notice.text() == guide_view.NO_RUN
    assert reads.on_gui_thread() == []


def test_the_model_tab_waits_for_the_reads_and_opens_the_guide_when_its_read_is_in(qtbot, study, reads):
    from usdemo.gui.model.tab import ModelTab

    tab = ModelTab(study)
    qtbot.addWidget(tab)
    tab.show_view("runs")
    assert not tab.ready()  # a screenshot would show "reading the study…"
    tab.show_view("guide")
    assert not tab.ready() and tab.guide.worker is None  # no run to open yet
    reads.gate.set()
    qtbot.waitUntil(lambda: tab.runs.study_shown and tab.guide.study_shown, timeout=TIMEOUT_MS)
    assert tab._guide_opened  # opened when its read came in, without a second look at the view
    qtbot.waitUntil(tab.ready, timeout=120_000)
    assert tab.guide.guide is not None and tab.guide.decisions
    tab.show_view("runs")
    assert tab.ready()
    assert reads.on_gui_thread() == []
    assert tab.shutdown()
