"""The full-size simulated rig (640x480 at 60 fps) recorded through the GUI while it previews.

The recorder must never lose a sample to the preview: nothing dropped in its queues,
and every sample the rig produced between the first and the last one recorded is either
in the file or counted as dropped upstream (gaps in the device's counter for IMU and
F/T; gaps on the frame grid of the phantom's true times for video). Upstream drops
happen when the simulated capture card itself falls behind (other work on the same CPU
cores); their share is printed, not asserted, so the test does not flake under load.
"""

import numpy as np
import pytest
from PySide6.QtCore import Qt

from gui_helpers import wait_ready, wait_recording, wait_stopped
from usdemo.acquire.rig import simulated_config
from usdemo.recording import Recording

SECONDS = 4.0


def missing_in_span(rec, name) -> int:
    """Samples produced between the first and last recorded one that the file lacks."""
    stream = rec.stream(name)
    if name == "video":
        true = rec.sim_truth()["video"]["true_t_ns"]
        k = np.unique(np.round(true * stream.nominal_rate_hz / 1e9).astype(np.int64))
    else:
        k = np.unique(stream.seq)
    return int(k.max() - k.min() + 1 - len(k))


@pytest.mark.slow
def test_full_size_rig_records_every_sample_while_previewing(qtbot, make_tab, capsys):
    tab = make_tab(simulated_config(video_size=(640, 480), video_fps=60.0, demonstration_s=60.0))
    tab.panel.subject.setText("S60")
    wait_ready(qtbot, tab, timeout=20_000)
    shown_before = tab.video.frames_shown
    qtbot.mouseClick(tab.panel.record_button, Qt.LeftButton)
    wait_recording(qtbot, tab)
    path = tab.session.recorder.path
    qtbot.waitUntil(lambda: tab.session.recorder.elapsed_s() >= SECONDS, timeout=60_000)
    qtbot.mouseClick(tab.panel.stop_button, Qt.LeftButton)
    wait_stopped(qtbot, tab)
    shown = tab.video.frames_shown - shown_before
    assert shown > 0  # the preview ran during the recording

    status = tab.session.last_status
    lines = []
    with Recording.open(path) as rec:
        assert rec.complete and rec.frame_shape == (480, 640)
        for name, st in status.streams.items():
            stream = rec.stream(name)
            n = len(stream)
            assert st.queue_drops == 0, f"{name}: the recorder dropped {st.queue_drops} samples"
            assert n == st.written, f"{name}: {n} in the file, {st.written} written"
            missing = missing_in_span(rec, name)
            assert missing <= st.dropped, f"{name}: {missing} samples missing from the file, {st.dropped} counted"
            t = np.asarray(stream.t_ns, dtype=np.float64)
            expected = (t[-1] - t[0]) * 1e-9 * st.nominal_rate_hz + 1
            lines.append(f"{name}: {n} samples in {(t[-1] - t[0]) * 1e-9:.2f} s = {n / expected:.1%} of nominal "
                         f"{st.nominal_rate_hz:g} Hz; {st.dropped} dropped upstream, 0 by the recorder")
    with capsys.disabled():
        print(f"\n[640x480@60 through the GUI, {shown} preview frames drawn] " + " | ".join(lines))
