"""The Model tab's fixtures: one tiny phantom study with one tiny trained run, made once per session and copied
for each test (tests write runs and evaluations into it)."""

from __future__ import annotations

import shutil
import sys
from pathlib import Path

import pytest
import torch

sys.path.insert(0, str(Path(__file__).parent))
torch.set_num_threads(1)  # tiny models: a second thread only spins on a shared core

from phantom_study import make_study, tiny_config  # noqa: E402

from usdemo.study import Study  # noqa: E402

RUN = "tiny"


@pytest.fixture(scope="session")
def made_study(tmp_path_factory) -> Path:
    from usdemo.jobs import run_to_end
    from usdemo.model.runs import train_job

    root = tmp_path_factory.mktemp("model-tab") / "study"
    study = make_study(root)
    run_to_end(train_job(tiny_config(study, study.runs_dir / RUN).replace(epochs=2, warm_start_epochs=0)))
    return root


@pytest.fixture
def study(made_study, tmp_path) -> Study:
    """A copy of the phantom study with its run (overrides tests/gui's empty study, so make_tab records into it)."""
    root = tmp_path / "study"
    shutil.copytree(made_study, root)
    return Study.open(root)


@pytest.fixture
def shown_guide_view(qtbot, study):
    """The Guide view on the study, shown at the window's size and exposed, its runs and recordings read (off the
    GUI thread)."""
    from usdemo.gui.model.guide_view import GuideView

    view = GuideView(study)
    qtbot.addWidget(view)
    view.resize(1280, 800)
    view.show()
    qtbot.waitExposed(view)
    qtbot.waitUntil(lambda: view.study_shown and not view.reading, timeout=60_000)
    return view
