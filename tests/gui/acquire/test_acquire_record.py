"""Record a session through the Acquire tab's buttons, as a sonographer would."""

from PySide6.QtCore import Qt

from gui_helpers import wait_ready, wait_recording, wait_stopped
from usdemo.recording import Recording


def background(widget):
    """The colour a person sees inside a field, right of any text."""
    return widget.grab().toImage().pixelColor(widget.width() - 8, widget.height() // 2).name()


def test_record_and_stop_through_the_buttons(qtbot, make_tab, study):
    tab = make_tab()
    panel = tab.panel
    qtbot.waitUntil(lambda: panel.record_button.isEnabled() and not tab.session.problems(), timeout=10_000)
    assert not panel.stop_button.isEnabled()
    qtbot.keyClicks(panel.subject, "S07")
    qtbot.keyClicks(panel.operator, "sonographer A")
    panel.notes.setPlainText("left kidney, supine")
    editable = background(panel.subject)
    qtbot.mouseClick(panel.record_button, Qt.LeftButton)
    wait_recording(qtbot, tab)
    assert panel.rec_label.text().endswith("RECORDING")
    assert panel.subject.isReadOnly() and not panel.record_button.isEnabled()
    assert background(panel.subject) != editable  # read-only, and it looks it
    qtbot.keyClicks(panel.subject, "X")
    assert panel.subject.text() == "S07"
    path = tab.session.recorder.path
    assert path.parent == study.recordings_dir and path.name.startswith("S07_")
    qtbot.waitUntil(lambda: tab.session.recorder.elapsed_s() > 1.0, timeout=10_000)
    qtbot.keyClicks(panel.marker_text, "kidney in view")
    qtbot.mouseClick(panel.marker_button, Qt.LeftButton)
    qtbot.mouseClick(panel.marker_button, Qt.LeftButton)
    qtbot.waitUntil(lambda: panel.elapsed.text() != "00:00.0" and panel.size.text().endswith("MB"), timeout=5_000)
    qtbot.mouseClick(panel.stop_button, Qt.LeftButton)
    wait_stopped(qtbot, tab)
    qtbot.waitUntil(lambda: panel.record_button.isEnabled() and not tab.session.problems(), timeout=5_000)
    assert panel.rec_label.text() == "NOT RECORDING" and not panel.subject.isReadOnly()
    assert "Last recording" in panel.last.text()

    status = tab.session.last_status
    assert status.stop_reason == "stopped by user" and not status.error
    with Recording.open(path) as rec:
        assert rec.complete and rec.subject == "S07" and rec.operator == "sonographer A"
        assert rec.notes == "left kidney, supine"
        markers = [e.detail for e in rec.events if e.kind == "marker"]
        assert markers == ["kidney in view", "marker 2"]
        for name, st in status.streams.items():
            assert len(rec.stream(name)) == st.written > 0
            assert st.queue_drops == 0
    assert study.recordings() == [path]


def test_an_empty_subject_is_refused_and_said_so(qtbot, make_tab, study):
    tab = make_tab()
    wait_ready(qtbot, tab, timeout=10_000)
    tab.panel.subject.setText("   ")
    below = tab.devices.mapTo(tab, tab.devices.rect().topLeft()).y()
    qtbot.mouseClick(tab.panel.record_button, Qt.LeftButton)
    assert tab.session.recorder is None
    assert "pseudonym" in tab.banner.text() and tab.banner.isVisibleTo(tab)
    assert "border" in tab.panel.subject.styleSheet()
    assert study.recordings() == []
    tab.layout().activate()  # lay the tab out now, with the banner shown
    assert tab.devices.mapTo(tab, tab.devices.rect().topLeft()).y() == below  # the banner pushed nothing down
    # typing the subject answers the banner: it goes, and nothing moved for it
    tab.panel.subject.clear()
    qtbot.keyClicks(tab.panel.subject, "S01")
    assert not tab.banner.isVisibleTo(tab) and "border" not in tab.panel.subject.styleSheet()
    tab.layout().activate()
    assert tab.devices.mapTo(tab, tab.devices.rect().topLeft()).y() == below


def press_ctrl_r(qtbot, tab):
    """Ctrl+R as the keyboard gives it: the shortcut "clicks" Record (after its ~100 ms press animation)."""
    tab.activateWindow()
    qtbot.waitUntil(tab.isActiveWindow, timeout=5_000)
    qtbot.keyClick(tab.panel.subject, Qt.Key_R, Qt.ControlModifier)


def test_the_next_recording_asks_for_its_subject(qtbot, make_tab, study):
    tab = make_tab()
    panel = tab.panel
    panel.subject.setText("S01")
    panel.operator.setText("sonographer A")
    panel.notes.setPlainText("left kidney")
    qtbot.waitUntil(lambda: panel.record_button.isEnabled() and not tab.session.problems(), timeout=10_000)
    press_ctrl_r(qtbot, tab)
    wait_recording(qtbot, tab)
    qtbot.mouseClick(panel.stop_button, Qt.LeftButton)
    wait_stopped(qtbot, tab)
    qtbot.waitUntil(lambda: panel.record_button.isEnabled() and not tab.session.problems(), timeout=5_000)
    # the form is ready for the next subject: the operator stays, the subject and notes go
    qtbot.waitUntil(lambda: panel.subject.text() == "", timeout=5_000)
    assert panel.notes.toPlainText() == "" and panel.operator.text() == "sonographer A"
    assert panel.same_subject.isVisibleTo(panel) and "S01" in panel.same_subject.text()

    press_ctrl_r(qtbot, tab)  # one Ctrl+R more: no new file under the old pseudonym
    qtbot.waitUntil(lambda: "pseudonym" in tab.banner.text() and tab.banner.isVisibleTo(tab), timeout=5_000)
    assert tab.session.recorder is None and len(study.recordings()) == 1

    qtbot.mouseClick(panel.same_subject, Qt.LeftButton)  # "same subject again" is a decision
    assert panel.subject.text() == "S01" and not tab.banner.isVisibleTo(tab)
    press_ctrl_r(qtbot, tab)
    wait_recording(qtbot, tab)
    qtbot.mouseClick(panel.stop_button, Qt.LeftButton)
    wait_stopped(qtbot, tab)
    qtbot.waitUntil(lambda: len(study.recordings()) == 2 and panel.subject.text() == "", timeout=10_000)
    files = study.recordings()
    assert len({f.name for f in files}) == 2
    for f in files:
        with Recording.open(f) as rec:
            assert rec.complete and rec.subject == "S01" and rec.operator == "sonographer A"
