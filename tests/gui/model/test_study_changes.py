"""One change signal per study (usdemo.gui.study_hub): labels merged in this window, files written by another
process and runs appearing reach every view of the window without reopening the study."""

from __future__ import annotations

import shutil

from PySide6.QtCore import Qt

TIMEOUT_MS = 60_000


def _status(view, name):
    return next(s for s in view.statuses if s.path.name == name)


def _window(qtbot, study):
    from usdemo.gui.main_window import MainWindow

    window = MainWindow(study, autostart=False)
    qtbot.addWidget(window)
    window.show()
    return window


def test_labels_merged_in_the_window_reach_the_train_view(qtbot, study):
    from usdemo.sim.annotators import simulate_annotators
    from usdemo.sim.record import SimulateConfig, simulate_recording
    from usdemo.jobs import run_to_end

    path = study.recordings_dir / "SIM-04_scan.h5"
    run_to_end(simulate_recording(path, SimulateConfig(subject=4, seconds=6.0, seed=4, size=(64, 64), video_fps=3.0,
                                                       imu_hz=50.0, ft_hz=100.0)))
    simulate_annotators(path, n=3, seed=0, study=study.root)  # labelled, not merged yet
    window = _window(qtbot, study)
    train = window.model.train
    before = _status(train, path.name)
    assert before.annotators == 3 and before.source in ("none", "phantom")
    used = sum(s.usable for s in train.statuses)
    window.show_tab("annotate")
    assert window.annotate.open_recording(path)
    window.annotate.review_panel.save.click()  # "Save merged labels": merged.csv / merged.json
    qtbot.waitUntil(lambda: _status(train, path.name).source == "merged", timeout=TIMEOUT_MS)
    assert f"Training uses {used + (before.source == 'none')} recording(s)" in train.data_note.text()
    node = next(train.tree.topLevelItem(i) for i in range(train.tree.topLevelItemCount())
                if train.tree.topLevelItem(i).text(0) == "SIM-04")
    assert node.child(0).text(2).startswith("merged, 3 annotators")


def test_another_process_writing_the_study_reaches_every_view(qtbot, study):
    from usdemo.annotate.store import LabelStore
    from usdemo.recording import Recording

    window = _window(qtbot, study)
    train, runs = window.model.train, window.model.runs
    assert _status(train, "SIM-01_scan.h5").source == "merged"
    # The window's first look at the folder is back (what differs from it is news).
    qtbot.waitUntil(lambda: getattr(window, "hub", None) is None or window.hub._state is not None, timeout=TIMEOUT_MS)
    with Recording.open(study.recordings_dir / "SIM-01_scan.h5") as rec:
        session = str(rec.session_id)
    for merged in LabelStore.for_study(study.root).folder(session).glob("merged.*"):
        merged.unlink()  # as `rm` in a terminal would
    shutil.copytree(study.runs_dir / "tiny", study.runs_dir / "tiny-copy")  # a run trained elsewhere
    qtbot.waitUntil(lambda: _status(train, "SIM-01_scan.h5").source != "merged", timeout=TIMEOUT_MS)
    window.show_tab("model")
    window.model.show_view("runs")
    qtbot.waitUntil(lambda: runs.table.rowCount() == 2, timeout=TIMEOUT_MS)
    assert {runs.table.item(r, 0).text() for r in range(2)} == {"tiny", "tiny-copy"}
    # The Annotate tab hears of a recording written by another process and offers it.
    shutil.copy(study.recordings_dir / "SIM-02_scan.h5", study.recordings_dir / "SIM-02_copy.h5")
    box = window.annotate.recording_box
    qtbot.waitUntil(lambda: box.findData(str(study.recordings_dir / "SIM-02_copy.h5")) >= 0, timeout=TIMEOUT_MS)


def test_resume_works_from_the_run_folder_after_reopening(qtbot, study):
    """A training stopped in one window resumes in a window opened afterwards (last.pt is in the run folder)."""
    from test_model_tab import _tiny

    from usdemo.gui.model.tab import ModelTab

    first = ModelTab(study)
    qtbot.addWidget(first)
    _tiny(first.train.form, epochs=2)
    first.train.form.epochs.setValue(3)
    qtbot.mouseClick(first.train.train_button, Qt.LeftButton)
    qtbot.waitUntil(lambda: first.train.curves.points("val_accuracy") >= 1, timeout=120_000)
    first.train.stop()
    qtbot.waitUntil(lambda: first.train.worker is None, timeout=120_000)
    out = first.train.current_out
    assert (out / "last.pt").is_file() and not (out / "report.json").exists()
    first.shutdown()
    first.close()

    again = ModelTab(study)  # the window reopened: nothing of the first one is left
    qtbot.addWidget(again)
    view = again.train
    assert view.resume_button.isEnabled(), view.resume_button.toolTip()
    assert out.name in view.resume_button.toolTip()
    qtbot.mouseClick(view.resume_button, Qt.LeftButton)
    qtbot.waitUntil(lambda: view.worker is None, timeout=120_000)
    assert "finished" in view.status.text(), view.error.text()
    assert (out / "report.json").is_file()
    assert not view.resume_button.isEnabled()
