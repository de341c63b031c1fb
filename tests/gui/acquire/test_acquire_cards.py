"""The device cards: the text follows the light, a card never changes height (the Session form below stays
under the pointer), the state word and the detail line are never cut; the window's status bar drops another
tab's old error when the tab changes."""

from __future__ import annotations

from PySide6.QtCore import QPoint, QRect, Qt
from PySide6.QtWidgets import QApplication, QLineEdit, QVBoxLayout, QWidget

from usdemo.acquire.health import Health
from usdemo.gui.acquire.device_panel import COLOURS, DevicePanel

NAMES = ("video", "imu", "ft", "igtl")
DETAIL = "30 frames/s · none lost · delay 9.1 ms"


def _shown(qtbot, width=1280):
    page = QWidget()
    panel = DevicePanel()
    panel.set_streams(NAMES)
    below = QLineEdit()  # stands for the Session form's Subject field
    layout = QVBoxLayout(page)
    layout.addWidget(panel)
    layout.addWidget(below)
    layout.addStretch(1)
    qtbot.addWidget(page)
    page.resize(width, 700)
    page.show()
    qtbot.waitExposed(page)
    return page, panel, below


def _settle():
    for _ in range(3):
        QApplication.processEvents()


def test_a_past_error_beside_a_green_light_is_said_as_past(qtbot):
    page, panel, below = _shown(qtbot)
    row = panel.rows["imu"]
    row.show_health(Health("bad", "NO DATA", DETAIL, "no data from the IMU for 1 s"))
    assert row.light.level == "bad" and COLOURS["bad"] in row.error.styleSheet()
    assert row.error.text() == "no data from the IMU for 1 s"
    row.show_health(Health("ok", "OK", DETAIL, "no data from the IMU for 1 s"))  # the device recovered
    assert row.light.level == "ok"
    assert row.error.text().startswith("earlier: ") and COLOURS["bad"] not in row.error.styleSheet()


def test_cards_keep_their_height_and_nothing_is_cut(qtbot):
    page, panel, below = _shown(qtbot)
    _settle()
    heights = {n: r.height() for n, r in panel.rows.items()}
    y = below.mapTo(page, QPoint(0, 0)).y()
    long = "the IMU sent nothing for 1.2 s: check its cable and its power, then press Reconnect " * 2
    panel.show_health({n: Health("warn", "LOW RATE", DETAIL, long) for n in NAMES})
    _settle()
    assert {n: r.height() for n, r in panel.rows.items()} == heights
    assert below.mapTo(page, QPoint(0, 0)).y() == y, "the Session form moved under the pointer"
    for row in panel.rows.values():
        word = row.word
        assert word.width() >= word.fontMetrics().horizontalAdvance("LOW RATE"), "LOW RATE is cut"
        detail = row.detail
        need = detail.fontMetrics().boundingRect(QRect(0, 0, detail.width(), 10_000), Qt.TextWordWrap, DETAIL).height()
        assert need <= detail.height(), f"the detail line is cut: needs {need} px, has {detail.height()}"
    panel.show_health({n: Health("ok", "OK", DETAIL, "") for n in NAMES})
    _settle()
    assert {n: r.height() for n, r in panel.rows.items()} == heights
    assert below.mapTo(page, QPoint(0, 0)).y() == y


def test_the_status_bar_drops_another_tabs_old_error(qtbot, study):
    from usdemo.gui.main_window import MainWindow

    window = MainWindow(study, autostart=False)
    qtbot.addWidget(window)
    window.show()
    window.show_tab("annotate")
    window.annotate.message.emit("error", "that recording cannot be opened")
    assert "cannot be opened" in window.statusBar().currentMessage()
    window.show_tab("model")
    assert window.statusBar().currentMessage() == ""
    window.model.message.emit("error", "no labelled recordings")
    window.show_tab("model")  # the same tab: its line stays
    assert "no labelled recordings" in window.statusBar().currentMessage()
    window.close()
