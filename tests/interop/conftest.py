"""Fixtures for the interop tests: small recordings made once per session."""

import pytest
from interop_data import make_streams, write_recording


@pytest.fixture(scope="session")
def streams() -> dict:
    return make_streams()


@pytest.fixture(scope="session")
def recording(tmp_path_factory, streams):
    path = tmp_path_factory.mktemp("rec") / "scan.h5"
    write_recording(path, streams)
    return path


@pytest.fixture(scope="session")
def video_only(tmp_path_factory, streams):
    path = tmp_path_factory.mktemp("cine") / "cine.h5"
    write_recording(path, streams, streams=("video",))
    return path


@pytest.fixture(scope="session")
def labelled(tmp_path_factory, streams):
    """A recording whose annotator 'ann' marked frames 0-9 good and 10-14 unacceptable."""
    from usdemo.annotate import open_labels

    path = tmp_path_factory.mktemp("labelled") / "scan.h5"
    write_recording(path, streams)
    with open_labels(path, "ann") as labels:
        labels.set_runs([(0, 10, 1), (10, 15, 0)], source="test")
    return path
