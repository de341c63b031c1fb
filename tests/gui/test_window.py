"""The window: three tabs, the study, and closing while a recording runs."""

from PySide6.QtCore import Qt
from PySide6.QtWidgets import QMessageBox

from gui_helpers import wait_ready, small_rig, wait_recording, wait_running
from usdemo.gui.main_window import MainWindow
from usdemo.recording import Recording
from usdemo.sim.record import SimulateConfig, simulate_recording
from usdemo.study import Study, recent_studies


def open_window(qtbot, study, **kw):
    window = MainWindow(study, small_rig(), **kw)
    qtbot.addWidget(window)
    window.show()
    return window


def start_recording(qtbot, window, subject="S03"):
    tab = window.acquire
    wait_running(qtbot, tab)
    tab.panel.subject.setText(subject)
    wait_ready(qtbot, tab, timeout=10_000)
    qtbot.mouseClick(tab.panel.record_button, Qt.LeftButton)
    wait_recording(qtbot, tab)
    qtbot.waitUntil(lambda: tab.session.recorder.status().streams["ft"].written > 100, timeout=20_000)
    return tab.session.recorder.path


def test_closing_while_recording_asks_then_leaves_a_valid_file(qtbot, study, monkeypatch):
    for _ in simulate_recording(study.recordings_dir / "S02_20240101-100000.h5",
                                SimulateConfig(subject=2, seconds=1.0, size=(96, 72))):
        pass  # a recording for the Annotate tab to show
    window = open_window(qtbot, study)
    annotate = window.annotate
    qtbot.waitUntil(lambda: annotate.ref is not None and annotate.displayed == 0, timeout=30_000)
    annotate.set_annotator("alice")
    path = start_recording(qtbot, window)
    answers = [QMessageBox.No, QMessageBox.Yes]
    asked = []
    monkeypatch.setattr(QMessageBox, "question", lambda *a, **k: asked.append(a[1]) or answers.pop(0))

    assert not window.close()  # "No": the window stays, the recording goes on
    assert window.isVisible() and window.acquire.session.recorder.state == "recording"
    # ... and every tab is alive: the Annotate tab still shows its recording and steps through it
    assert annotate.ref is not None and annotate.cache is not None
    window.show_tab("annotate")
    qtbot.keyClick(annotate.frame_view, Qt.Key_Right)
    qtbot.waitUntil(lambda: annotate.displayed == 1, timeout=10_000)
    assert window.acquire.timer.isActive()
    assert window.close()  # "Yes": stopped cleanly, then closed
    assert len(asked) == 2 and not window.isVisible()
    assert window.acquire.session.acquisition is None  # the devices are closed too
    with Recording.open(path) as rec:
        assert rec.complete
        assert all(len(rec.stream(n)) > 0 for n in ("video", "imu", "ft"))
        stop = [e for e in rec.events if e.kind == "stop"]
        assert stop and stop[0].detail == "application closed"


def test_three_tabs_each_made_with_the_study(qtbot, study):
    window = open_window(qtbot, study, autostart=False)
    names = [window.tabs.tabText(i) for i in range(window.tabs.count())]
    assert names == ["Acquire", "Annotate", "Model"]
    assert [window.tabs.widget(i) for i in range(3)] == list(window.all_tabs())
    assert all(tab.study is study for tab in (window.annotate, window.model))
    assert window.acquire.session.study is study
    assert window.tabs.indexOf(window.model) == names.index("Model")
    views = [window.model.views.tabText(i) for i in range(window.model.views.count())]
    assert views == ["Train", "Runs", "Ablation", "Guide"]
    window.show_tab("model")
    assert window.tabs.currentWidget() is window.model
    window.show_tab("guide")  # the Model tab's Guide view
    assert window.tabs.currentWidget() is window.model and window.model.views.currentWidget() is window.model.guide
    assert study.name in window.windowTitle()


def test_tab_messages_reach_the_status_bar_and_new_recordings_the_annotate_tab(qtbot, study, monkeypatch):
    window = open_window(qtbot, study, autostart=False)
    window.annotate.say("3 of 120 frames labelled")
    assert window.statusBar().currentMessage() == "3 of 120 frames labelled"
    refreshed = []
    monkeypatch.setattr(window.annotate, "refresh_recordings", lambda: refreshed.append(True))
    window.acquire.recording_saved.emit(str(study.recordings_dir / "S01_x.h5"))
    assert refreshed == [True]  # a new recording is offered for labelling at once


def test_studies_are_remembered_and_switched(qtbot, study, tmp_path):
    other = Study.open(tmp_path / "other")
    assert recent_studies()[:2] == [other.root, study.root]
    window = open_window(qtbot, study, autostart=False)
    window._fill_recent()
    listed = [a.text() for a in window.recent_menu.actions()]
    assert str(other.root) in listed and str(study.root) in listed
    window.switch_study(other.root, create=False)
    assert window.study.root == other.root and window.acquire.session.study.root == other.root
    assert window.annotate.study.root == other.root and window.model.study.root == other.root
    assert window.model.train.study.root == other.root and window.model.guide.study.root == other.root
    assert "other" in window.windowTitle()


def test_opening_a_folder_that_is_no_study_says_so(qtbot, study, tmp_path, monkeypatch):
    warnings = []
    monkeypatch.setattr(QMessageBox, "warning", lambda *a, **k: warnings.append(a[2]))
    window = open_window(qtbot, study, autostart=False)
    (tmp_path / "plain").mkdir()
    window.switch_study(tmp_path / "plain", create=False)
    assert window.study is study
    assert warnings and "not a usdemo study" in warnings[0]
    assert "not a usdemo study" in window.statusBar().currentMessage()


def test_the_start_dialog_lists_recent_studies_and_opens_one(qtbot, study, tmp_path):
    from usdemo.gui.study_dialog import StudyChooser

    chooser = StudyChooser()
    qtbot.addWidget(chooser)
    assert chooser.recent.count() >= 1
    assert chooser.recent.item(0).data(Qt.UserRole) == str(study.root)
    assert not chooser.choose(tmp_path / "missing", create=False)
    assert "not a usdemo study" in chooser.error.text()
    assert chooser.choose(tmp_path / "fresh", create=True)
    assert chooser.study.root == (tmp_path / "fresh").resolve() and (tmp_path / "fresh" / "recordings").is_dir()


def test_each_model_view_can_be_shown_by_name(qtbot, study):
    window = open_window(qtbot, study, autostart=False)
    for name in ("runs", "ablation", "guide"):
        window.show_tab(name)
        assert window.tabs.currentWidget() is window.model
        assert window.model.views.currentWidget() is getattr(window.model, name)
