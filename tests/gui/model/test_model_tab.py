"""The Model tab from its buttons (pytest-qt, offscreen): train and stop and resume, curves, the runs table,
an evaluation, errors shown in the tab, the guide view's overlays equal to `usdemo guide`, live guidance."""

import html
import json
import time

import pytest
import torch
from PySide6.QtCore import Qt, QTimer

from usdemo.cli import main
from usdemo.gui.model.runs_view import COLUMNS
from usdemo.gui.model.tab import ModelTab

TIMEOUT_MS = 120_000


def _tab(qtbot, study, session=None):
    tab = ModelTab(study, session)
    qtbot.addWidget(tab)
    tab.resize(1280, 800)
    tab.show()
    return tab


def _tiny(form, epochs=2):
    form.set_backbone("small")
    form.image_size.setValue(32)
    form.warm.setValue(0)
    form.epochs.setValue(epochs)
    form.batch.setValue(8)
    form.device.setCurrentText("cpu")


def test_train_stop_resume_from_the_buttons_with_curves_and_a_responsive_window(qtbot, study, capsys):
    tab = _tab(qtbot, study)
    view = tab.train
    _tiny(view.form, epochs=2)
    # Responsive: training runs beside the event loop (a 20 ms timer keeps ticking), and nothing the training
    # makes the GUI thread do (a progress record, an epoch's curves) takes it 100 ms of CPU. The gaps between
    # ticks depend on the machine's load, so they are printed, not asserted.
    ticks, handled = [], []
    timer = QTimer()
    timer.timeout.connect(lambda: ticks.append(time.monotonic()))

    def timed(slot):
        def run(*args):
            t0 = time.thread_time()
            slot(*args)
            handled.append((time.thread_time() - t0, getattr(args[0], "kind", "end")))
        return run

    view._progress, view._finished = timed(view._progress), timed(view._finished)
    timer.start(20)
    qtbot.mouseClick(view.train_button, Qt.LeftButton)
    assert not view.train_button.isEnabled() and view.stop_button.isEnabled()
    qtbot.waitUntil(lambda: view.curves.points("val_accuracy") >= 1, timeout=TIMEOUT_MS)
    assert view.curves.points("train_loss") >= 1 and view.progress.value() > 0
    assert "samples/s" in view.status.text() or "epoch" in view.status.text()
    qtbot.mouseClick(view.stop_button, Qt.LeftButton)
    qtbot.waitUntil(lambda: view.worker is None, timeout=TIMEOUT_MS)
    timer.stop()
    assert len(ticks) >= 5 and len(handled) >= 3
    slowest = max(handled)
    assert slowest[0] < 0.1, f"a training record ({slowest[1]}) kept the GUI thread busy {slowest[0] * 1e3:.0f} ms"
    gaps = sorted(b - a for a, b in zip(ticks, ticks[1:]))
    with capsys.disabled():
        print(f"\n[GUI timer while training: {len(ticks)} ticks, median gap {gaps[len(gaps) // 2] * 1e3:.0f} ms, "
              f"longest {gaps[-1] * 1e3:.0f} ms; longest handler {slowest[0] * 1e3:.1f} ms CPU]")
    out = view.current_out
    assert "stopped" in view.status.text() and view.resume_button.isEnabled()
    done = len((out / "metrics.csv").read_text().splitlines()) - 1
    assert done == 1
    tab.show_view("runs")  # the finished training made it stale: it re-reads the runs off the GUI thread
    qtbot.waitUntil(lambda: tab.runs.study_shown and not tab.runs.reading, timeout=TIMEOUT_MS)
    names = [tab.runs.table.item(r, 0).text() for r in range(tab.runs.table.rowCount())]
    assert out.name in names
    qtbot.mouseClick(view.resume_button, Qt.LeftButton)
    qtbot.waitUntil(lambda: view.worker is None, timeout=TIMEOUT_MS)
    assert "finished" in view.status.text(), view.error.text()
    assert view.curves.points("val_accuracy") == 2  # the epochs before the stop and after the resume
    tab.runs.refresh()
    qtbot.waitUntil(lambda: not tab.runs.reading, timeout=TIMEOUT_MS)
    row = [r for r in range(tab.runs.table.rowCount()) if tab.runs.table.item(r, 0).text() == out.name][0]
    assert tab.runs.table.item(row, COLUMNS.index("status")).text().startswith("finished")


def test_errors_a_researcher_can_make_are_said_in_the_tab(qtbot, study, tmp_path):
    tab = _tab(qtbot, study)
    view = tab.train
    _tiny(view.form)
    view.statuses = [s for s in view.statuses if not s.usable]
    qtbot.mouseClick(view.train_button, Qt.LeftButton)
    assert "no labelled recordings" in view.error.text()
    view.refresh()
    view.statuses = [s for s in view.statuses if s.subject in ("SIM-01", "EXT-01")]
    qtbot.mouseClick(view.train_button, Qt.LeftButton)
    assert "one subject" in view.error.text()
    view.refresh()
    weights = tmp_path / "vgg16.pth"  # torchvision's plain VGG-16 layout offered to the batch-norm small backbone
    torch.save({"features.0.weight": torch.zeros(64, 3, 3, 3), "features.2.weight": torch.zeros(64, 64, 3, 3)}, weights)
    view.form.pretrained.setText(str(weights))
    view.form.warm.setValue(1)
    qtbot.mouseClick(view.train_button, Qt.LeftButton)
    qtbot.waitUntil(lambda: view.worker is None, timeout=TIMEOUT_MS)
    assert "does not match the small backbone" in view.error.text()
    assert view.train_button.isEnabled()


def test_open_a_run_evaluate_it_and_compare(qtbot, study):
    tab = _tab(qtbot, study)
    tab.show_view("runs")
    runs = tab.runs
    qtbot.waitUntil(lambda: runs.study_shown and not runs.reading, timeout=TIMEOUT_MS)  # read off the GUI thread
    assert runs.table.rowCount() == 1 and runs.table.item(0, 0).text() == "tiny"
    assert runs.detail.curves.points("val_accuracy") == 2
    assert runs.checked_recordings() == [str(study.recordings_dir / "SIM-03_scan.h5")]  # the validation subject
    qtbot.mouseClick(runs.eval_button, Qt.LeftButton)
    qtbot.waitUntil(lambda: runs.worker is None, timeout=TIMEOUT_MS)
    assert "accuracy" in runs.eval_status.text(), runs.eval_status.text()
    conf = [[int(runs.detail.confusion.item(r, c).text()) for c in range(2)] for r in range(2)]
    evaluation = json.loads(runs.selected().evaluations()[-1].read_text())
    assert conf == evaluation["confusion"]
    assert len(runs.detail.roc_curve.getData()[0]) == len(evaluation["roc"]["fpr"]) >= 2
    assert runs.detail.per_subject.item(0, 0).text() == "SIM-03"
    assert runs.compare_table.rowCount() > 10


def _decided(view, frame):
    return lambda: view.worker is None and view.shown is not None and view.shown["frame"] == frame


def test_guide_view_overlays_equal_usdemo_guide(qtbot, study, tmp_path, capsys):
    tab = _tab(qtbot, study)
    view = tab.guide
    view.controls.n.setValue(80)
    view.controls.seed.setValue(5)
    tab.show_view("guide")
    qtbot.waitUntil(lambda: len(view.decisions) >= 3 and view.worker is None, timeout=TIMEOUT_MS)
    assert tab.ready()
    rec = view.recordings[view.controls.recording.currentIndex()]
    view.go_to(17)
    qtbot.waitUntil(_decided(view, 17), timeout=TIMEOUT_MS)
    out = tmp_path / "g.json"
    assert main(["guide", str(study.runs_dir / "tiny" / "best.pt"), str(rec), "--frames", "17", "--n", "80",
                 "--seed", "5", "--json", str(out)]) == 0
    capsys.readouterr()
    cli = json.loads(out.read_text())["decisions"][0]
    shown = view.decision.to_dict()
    for key in ("current", "proposed", "accepted", "evaluations", "n_candidates"):
        assert shown[key] == cli[key]
    assert f"Q now {cli['current']['q']:.3f}" in view.info.text()
    assert f"proposal {cli['proposed']['q']:.3f}" in view.info.text()
    assert f"{cli['evaluations']} evaluations" in view.info.text() and "sampler <b>cem</b>" in view.info.text()
    assert view.gauge.q == pytest.approx(cli["current"]["q"], abs=1e-6)
    assert view.cloud.n == 80 and len(view.cloud.chosen.data) == 1
    heights = view.forces.proposed.opts["height"]
    assert heights[0] == pytest.approx(cli["proposed"]["wrench"][2], abs=1e-5)  # Fz first
    # the proposal in the words of `usdemo guide`, why it moved or stayed, the turn as tilt and twist
    assert html.escape(cli["advice"]) in view.info.text() and html.escape(cli["why"]) in view.info.text()
    assert cli["advice"].split(", ")[0] in view.overlay.toPlainText()
    turn = cli["turn"]
    tilt = f"tilt {turn['tilt_deg']:.1f}° toward {turn['toward']}" if turn["toward"] else "no tilt"
    assert view.orientation.text.toPlainText().startswith(tilt)
    assert len(view.q_curve.getData()[0]) > 20 and view.labels_strip.image is not None
    # Frames are numbered from 1 on screen, as in the Annotate tab: `--frames 17` is frame 18 here.
    assert view.frame_label.text().startswith("frame 18 of ")
    assert view.cursor.value() == 18 and view.q_curve.getData()[0].min() >= 1


def test_live_guidance_on_the_simulated_rig_while_recording(qtbot, study, make_tab):
    from gui_helpers import wait_ready, wait_recording, wait_stopped

    acquire = make_tab()
    tab = _tab(qtbot, study, acquire.session)
    view = tab.guide
    view.controls.n.setValue(100)
    view.controls.igtl.setChecked(True)
    view.controls.port.setValue(0)
    qtbot.waitUntil(lambda: view.study_shown and not view.reading, timeout=TIMEOUT_MS)  # read off the GUI thread
    acquire.panel.subject.setText("SIM-09")
    wait_ready(qtbot, acquire, timeout=20_000)
    qtbot.mouseClick(acquire.panel.record_button, Qt.LeftButton)
    wait_recording(qtbot, acquire)
    path = acquire.session.recorder.path
    view.controls.live.setChecked(True)
    qtbot.waitUntil(lambda: len(view.live_times) >= 6, timeout=TIMEOUT_MS)
    rate = (len(view.live_times) - 1) / (view.live_times[-1] - view.live_times[0])
    view.controls.live.setChecked(False)
    qtbot.waitUntil(lambda: view.worker is None, timeout=TIMEOUT_MS)
    qtbot.mouseClick(acquire.panel.stop_button, Qt.LeftButton)
    wait_stopped(qtbot, acquire)
    assert rate >= 2.0, f"{rate:.1f} decisions/s"
    assert view.live_result.sent >= 6 and view.live_result.address is not None
    assert view.shown is not None and view.cloud.n == 100
    from usdemo.recording import Recording

    with Recording.open(path) as rec:
        assert rec.complete
    for name, st in acquire.session.last_status.streams.items():
        assert st.queue_drops == 0, f"{name}: the recorder dropped {st.queue_drops} samples while guidance ran"


def test_ablation_launch_watch_table_and_chart(qtbot, study):
    tab = _tab(qtbot, study)
    _tiny(tab.train.form, epochs=1)
    tab.show_view("ablation")
    view = tab.ablation
    view.runs.setValue(3)  # three folds by subject: each tests one, one more chooses the checkpoint
    qtbot.mouseClick(view.launch, Qt.LeftButton)
    assert view.stop_button.isEnabled() and view.progress.maximum() == 12  # Net1-Net4 per fold, no warm start
    qtbot.waitUntil(lambda: view.worker is None, timeout=TIMEOUT_MS)
    assert view.status.text() == "ablation finished"
    assert view.log.count() == 12 and view.progress.value() == 12
    assert [view.table.item(r, 0).text() for r in range(view.table.rowCount())] == ["Net1", "Net2", "Net3", "Net4"]
    assert view.chart.pixmap() is not None and not view.chart.pixmap().isNull()


def test_quitting_during_a_training_asks_first(qtbot, study, monkeypatch):
    from PySide6.QtWidgets import QMessageBox

    from usdemo.gui.main_window import MainWindow

    window = MainWindow(study, autostart=False)
    qtbot.addWidget(window)
    window.show()
    _tiny(window.model.train.form, epochs=50)
    window.show_tab("model")
    qtbot.mouseClick(window.model.train.train_button, Qt.LeftButton)
    assert window.model.train.worker is not None
    asked = []

    def answer(reply):
        def question(parent, title, text, *args, **kwargs):
            asked.append((title, text))
            return reply
        return question

    monkeypatch.setattr(QMessageBox, "question", answer(QMessageBox.No))
    assert not window.close()  # No: the window stays, the training goes on
    assert window.isVisible() and window.model.train.worker is not None
    assert asked and asked[0][0] == "Stop the training?" and "last.pt" in asked[0][1]
    monkeypatch.setattr(QMessageBox, "question", answer(QMessageBox.Yes))
    assert window.close()
    assert window.model.train.worker is None


def test_the_ablation_checks_before_making_anything_and_one_training_runs_at_a_time(qtbot, study):
    tab = _tab(qtbot, study)
    _tiny(tab.train.form, epochs=1)
    tab.show_view("ablation")
    view = tab.ablation
    view.runs.setValue(5)
    tab.train.statuses = [s for s in tab.train.statuses if s.subject in ("SIM-01", "SIM-02")]  # two subjects
    before = sorted(p.name for p in study.runs_dir.iterdir())
    qtbot.mouseClick(view.launch, Qt.LeftButton)
    assert view.worker is None, "the ablation started although it cannot split two subjects"
    assert "at least 3 subjects" in view.status.text() and view.launch.isEnabled()
    assert sorted(p.name for p in study.runs_dir.iterdir()) == before  # no empty runs/ablation-* folder
    # One training at a time: while the Train view trains, the ablation says so and waits; and back.
    tab.train.refresh()
    _tiny(tab.train.form, epochs=50)
    qtbot.mouseClick(tab.train.train_button, Qt.LeftButton)
    assert tab.train.worker is not None
    assert not view.launch.isEnabled() and "a training is running" in view.status.text()
    view.start()
    assert view.worker is None and "a training is running" in view.status.text()
    tab.train.stop()
    qtbot.waitUntil(lambda: tab.train.worker is None, timeout=TIMEOUT_MS)
    assert view.launch.isEnabled() and "a training is running" not in view.status.text()
    _tiny(tab.train.form, epochs=1)
    view.runs.setValue(3)
    qtbot.mouseClick(view.launch, Qt.LeftButton)
    assert view.worker is not None
    assert not tab.train.train_button.isEnabled() and "an ablation is running" in tab.train.status.text()
    tab.train.train()
    assert tab.train.worker is None and "an ablation is running" in tab.train.error.text()
    view.worker.stop()
    qtbot.waitUntil(lambda: view.worker is None, timeout=TIMEOUT_MS)
    assert tab.train.train_button.isEnabled()


def test_the_train_form_names_the_objective_and_the_run_keeps_it(qtbot):
    from usdemo.gui.model.train_form import TrainForm

    form = TrainForm(["cpu"])
    qtbot.addWidget(form)
    assert form.objective.currentData() == "paper"  # the paper's recipe is the default
    assert form.config(["x.h5"], "out").objective == "paper"
    form.objective.setCurrentIndex(form.objective.findData("move"))
    assert form.config(["x.h5"], "out").objective == "move"
    form.variant.setCurrentIndex(form.variant.findData("image"))  # the image-only model has no branch to train
    assert not form.objective.isEnabled() and form.config(["x.h5"], "out").objective == "paper"
