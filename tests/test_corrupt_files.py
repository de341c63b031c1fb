"""Damaged files a user can end up with: a study.json, the recent-studies list, a
merged.json. Each gives one clear line (or, for the recent list, is ignored) and nothing
on disk is changed or lost."""

from __future__ import annotations

import json

import numpy as np
import pytest

from usdemo.annotate import LabelError, LabelStore, RecordingRef, load_merged_labels, merge_and_save
from usdemo.errors import ConfigError
from usdemo.study import Study, recent_studies, remember_study

SESSION = "6f1c2a4e-0000-4000-8000-00000000dcba"


@pytest.mark.parametrize(
    "content, match",
    [
        (b'{"format": "usdemo.study", "name": ', "unreadable study file"),  # torn JSON
        (b"\xff\xfe\x00garbage", "unreadable study file"),  # not UTF-8
        (b"[1, 2, 3]", "not a usdemo study file"),  # JSON, but not an object
        (b'"usdemo.study"', "not a usdemo study file"),
        (b'{"format": "someone.else"}', "not a usdemo study file"),
    ],
)
def test_corrupt_study_json_is_one_line_and_left_as_it_is(tmp_path, content, match):
    root = tmp_path / "study"
    root.mkdir()
    (root / "study.json").write_bytes(content)
    for create in (True, False):
        with pytest.raises(ConfigError, match=match) as info:
            Study.open(root, create=create)
        assert "\n" not in str(info.value) and "study.json" in str(info.value)
    assert (root / "study.json").read_bytes() == content  # nothing overwritten
    assert not (root / "recordings").exists()


@pytest.mark.parametrize(
    "content",
    [b"{not json", b"\xff\xfe\xfa", b"42", b'{"a": 1}', b"null", b'["\\u0000x", 7, null]', b'"abc"'],
)
def test_corrupt_recent_list_is_forgotten_not_fatal(tmp_path, content):
    good = Study.open(tmp_path / "good").root
    from usdemo import study as study_mod  # USDEMO_CONFIG_DIR is the suite's own folder (conftest)

    path = study_mod._recent_file()
    saved = path.read_bytes() if path.exists() else None
    try:
        path.write_bytes(content)
        assert recent_studies() == []
        remember_study(good)  # and the next open writes a fresh, valid list
        assert recent_studies()[0] == good
        assert json.loads(path.read_text())[0] == str(good)
    finally:
        if saved is None:
            path.unlink(missing_ok=True)
        else:
            path.write_bytes(saved)


def _merged(tmp_path):
    store = LabelStore.for_study(tmp_path)
    ref = RecordingRef(SESSION, 50)
    for name, cut in (("a", 20), ("b", 25), ("c", 30)):
        with store.open(ref, name) as labels:
            labels.set_range(0, cut, 1)
            labels.set_range(cut, 50, 0)
    [saved] = merge_and_save([(ref, store)])
    return saved


@pytest.mark.parametrize(
    "edit, match",
    [
        (lambda s: "{", "is unreadable"),
        (lambda s: "[]", "not a usdemo merged-labels file"),
        (lambda s: json.dumps({**s, "csv": None}), r"damaged \(no csv file and checksum\)"),
        (lambda s: json.dumps({k: v for k, v in s.items() if k != "n_frames"}), r"damaged \(n_frames is not a count\)"),
        (lambda s: json.dumps({**s, "n_frames": "50"}), r"damaged \(n_frames is not a count\)"),
        (lambda s: json.dumps({**s, "session_id": 3}), r"damaged \(no session_id\)"),
        (lambda s: json.dumps({**s, "annotators": ["a", "b"]}), r"damaged \(annotators is not a list"),
        (lambda s: json.dumps({**s, "csv": {**s["csv"], "file": "../../elsewhere.csv"}}), "must be a name in the same folder"),
        (lambda s: json.dumps({**s, "csv": {**s["csv"], "sha256": "0" * 64}}), "does not match merged.json"),
    ],
)
def test_invalid_merged_json_is_one_line(tmp_path, edit, match):
    saved = _merged(tmp_path)
    good = load_merged_labels(SESSION, study=tmp_path)
    assert np.array_equal(good[:20], np.ones(20)) and np.array_equal(good[30:], np.zeros(20))
    sidecar = json.loads(saved.json_path.read_text())
    saved.json_path.write_text(edit(sidecar))
    with pytest.raises(LabelError, match=match) as info:
        load_merged_labels(SESSION, study=tmp_path)
    assert "\n" not in str(info.value) and "usdemo labels merge" in str(info.value)
    # merging again repairs it from the journals: nothing was lost
    merge_and_save([(RecordingRef(SESSION, 50), LabelStore.for_study(tmp_path))])
    assert np.array_equal(load_merged_labels(SESSION, study=tmp_path), good)
