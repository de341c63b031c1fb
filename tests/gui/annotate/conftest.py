"""Fixtures of the Annotate tab tests: two small simulated recordings and shown tabs over a study holding them."""

from __future__ import annotations

import shutil

import pytest

from usdemo.gui.annotate.tab import AnnotateTab
from usdemo.sim.record import SimulateConfig, simulate_recording


@pytest.fixture(scope="session")
def sims(tmp_path_factory):
    """Two simulated 2 s recordings (61 frames each), made once for the module."""
    folder = tmp_path_factory.mktemp("annotate-sims")
    paths = []
    for k in range(2):
        path = folder / f"S{k + 1}_20240101-10000{k}.h5"
        for _ in simulate_recording(path, SimulateConfig(subject=k + 1, seconds=2.0, size=(96, 72), seed=k)):
            pass
        paths.append(path)
    return paths


@pytest.fixture
def labelled_study(study, sims):
    """A fresh study holding both recordings (every test labels its own copy)."""
    for path in sims:
        shutil.copy(path, study.recordings_dir / path.name)
    return study


@pytest.fixture
def make_annotate(qtbot, labelled_study):
    tabs = []

    def make(annotator="alice", **kwargs):
        kwargs.setdefault("decoder", "thread")  # one test below runs the decoder process
        tab = AnnotateTab(labelled_study, annotator=annotator, **kwargs)
        tab.ask = lambda question: True  # the user answers Yes to "open review mode?" (tests below ask otherwise)
        qtbot.addWidget(tab)
        tab.resize(1200, 800)
        tab.show()
        if tab.ref is not None:
            qtbot.waitUntil(lambda: tab.displayed == tab._wanted)
        tabs.append(tab)
        return tab

    yield make
    for tab in tabs:
        tab.shutdown()


