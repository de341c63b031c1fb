"""Record a session through the Acquire tab's buttons, as a sonographer would."""

from PySide6.QtCore import Qt

from gui_helpers import wait_recording, wait_stopped
from usdemo.recording import Recording


def test_record_and_stop_through_the_buttons(qtbot, make_tab, study):
    tab = make_tab()
    panel = tab.panel
    qtbot.waitUntil(lambda: panel.record_button.isEnabled(), timeout=10_000)
    assert not panel.stop_button.isEnabled()
    qtbot.keyClicks(panel.subject, "S07")
    qtbot.keyClicks(panel.operator, "sonographer A")
    panel.notes.setPlainText("left kidney, supine")
    qtbot.mouseClick(panel.record_button, Qt.LeftButton)
    wait_recording(qtbot, tab)
    assert panel.rec_label.text().endswith("RECORDING")
    assert panel.subject.isReadOnly() and not panel.record_button.isEnabled()
    path = tab.session.recorder.path
    assert path.parent == study.recordings_dir and path.name.startswith("S07_")
    qtbot.waitUntil(lambda: tab.session.recorder.elapsed_s() > 1.0, timeout=10_000)
    qtbot.keyClicks(panel.marker_text, "kidney in view")
    qtbot.mouseClick(panel.marker_button, Qt.LeftButton)
    qtbot.mouseClick(panel.marker_button, Qt.LeftButton)
    qtbot.waitUntil(lambda: panel.elapsed.text() != "00:00.0" and panel.size.text().endswith("MB"), timeout=5_000)
    qtbot.mouseClick(panel.stop_button, Qt.LeftButton)
    wait_stopped(qtbot, tab)
    qtbot.waitUntil(lambda: panel.record_button.isEnabled(), timeout=5_000)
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
    qtbot.waitUntil(lambda: tab.panel.record_button.isEnabled(), timeout=10_000)
    tab.panel.subject.setText("   ")
    qtbot.mouseClick(tab.panel.record_button, Qt.LeftButton)
    assert tab.session.recorder is None
    assert "pseudonym" in tab.banner.text() and tab.banner.isVisibleTo(tab)
    assert "border" in tab.panel.subject.styleSheet()
    assert study.recordings() == []


def test_two_recordings_get_two_files(qtbot, make_tab, study):
    tab = make_tab()
    tab.panel.subject.setText("S01")
    for _ in range(2):
        qtbot.waitUntil(lambda: tab.panel.record_button.isEnabled(), timeout=10_000)
        qtbot.mouseClick(tab.panel.record_button, Qt.LeftButton)
        wait_recording(qtbot, tab)
        qtbot.mouseClick(tab.panel.stop_button, Qt.LeftButton)
        wait_stopped(qtbot, tab)
        tab.session.last_status = None
    files = study.recordings()
    assert len(files) == 2 and len({f.name for f in files}) == 2
    for f in files:
        with Recording.open(f) as rec:
            assert rec.complete
