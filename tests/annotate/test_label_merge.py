"""Merge rules (ties, missing labels, adjudication), Dawid-Skene, the derived merged file."""

import json

import numpy as np
import pytest

from usdemo.annotate import (
    LabelError, StaleLabelsWarning, VoteRule, adjudicate, dawid_skene, load_merged_labels, merge, merge_and_save,
)
from usdemo.errors import ConfigError
from usdemo.sim.annotators import AnnotatorProfile, judge

ROWS = np.array(
    [
        [1, 1, 0],     # 0 majority 1
        [1, 0, -1],    # 1 tie
        [1, -1, -1],   # 2 one vote
        [0, 0, 0],     # 3 unanimous 0
        [-1, -1, -1],  # 4 nobody
        [1, 1, -1],    # 5 two of two
        [0, 1, 0],     # 6 majority 0
    ],
    dtype=np.int8,
)
NAMES = ["a", "b", "c"]


def test_vote_with_ties_and_too_few_votes():
    r = merge(ROWS, NAMES)
    assert list(r.labels) == [1, -1, -1, 0, -1, 1, 0]
    assert list(r.source) == ["majority", "tie", "too-few-votes", "unanimous", "too-few-votes", "unanimous", "majority"]
    assert list(r.disputed) == [True, True, False, False, False, False, True]
    assert r.counts()["undecided"] == 3


def test_vote_rules_are_configurable():
    one = merge(ROWS, NAMES, rule=VoteRule(min_votes=1))
    assert list(one.labels) == [1, -1, 1, 0, -1, 1, 0]
    three = merge(ROWS, NAMES, rule=VoteRule(min_votes=3))
    assert list(three.labels) == [1, -1, -1, 0, -1, -1, 0]
    as_bad = merge(ROWS, NAMES, rule=VoteRule(missing="bad"))
    assert list(as_bad.labels) == [1, 0, 0, 0, 0, 1, 0]
    assert list(as_bad.source[1:3]) == ["majority", "majority"]
    strict = merge(ROWS, NAMES, rule=VoteRule(missing="undecided"))
    assert list(strict.labels) == [1, -1, -1, 0, -1, -1, 0]
    assert list(strict.source) == ["majority", "incomplete", "too-few-votes", "unanimous", "too-few-votes", "incomplete", "majority"]
    four = merge(np.array([[1, 1, 0, 0], [1, 1, 1, 0]], np.int8), list("abcd"))
    assert list(four.labels) == [-1, 1] and four.source[0] == "tie"


@pytest.mark.parametrize("kwargs", [{"min_votes": 0}, {"missing": "maybe"}, {"min_votes": 1.5}])
def test_bad_rules(kwargs):
    with pytest.raises(ConfigError, match=r"^--(min-votes|missing) must be"):
        VoteRule(**kwargs)


def test_rule_is_recorded():
    assert VoteRule(3, "bad").to_dict() == {"min_votes": 3, "missing": "bad", "missing_means": "a missing label counts as a vote for 0 (for annotators who mark only good frames)"}


def test_adjudication_overrides_and_is_flagged():
    r = merge(ROWS, NAMES)
    decisions = np.full((7, 2), -1, np.int8)
    decisions[1, 0] = 1            # decides a tie
    decisions[0, 1] = 0            # overrules a majority
    decisions[6, 0], decisions[6, 1] = 1, 0  # two adjudicators disagree
    out = adjudicate(r, decisions, ["judge", "chief"])
    assert list(out.labels) == [0, 1, -1, 0, -1, 1, -1]
    assert list(out.source[[0, 1, 6]]) == ["adjudicated", "adjudicated", "adjudicators-disagree"]
    assert list(out.before_adjudication) == list(r.labels) and out.adjudicators == ("judge", "chief")
    assert list(r.labels) == [1, -1, -1, 0, -1, 1, 0]  # the vote's own result is untouched


def _annotated(n, accuracies, seed, missing=0.0):
    rng = np.random.default_rng(seed)
    truth = (rng.random(n) < 0.378).astype(np.int8)
    cols = []
    for k, acc in enumerate(accuracies):
        col = judge(AnnotatorProfile(f"a{k}", sensitivity=acc, specificity=acc), truth, None, rng)
        col[rng.random(n) < missing] = -1
        cols.append(col)
    return truth, np.stack(cols, axis=1)


def test_dawid_skene_recovers_the_much_better_annotator():
    truth, matrix = _annotated(4000, [0.99, 0.70, 0.70], seed=1)
    vote = merge(matrix, NAMES)
    ds = merge(matrix, NAMES, method="dawid-skene")
    vote_acc = np.mean(vote.labels == truth)
    ds_acc = np.mean(ds.labels == truth)
    assert 0.88 < vote_acc < 0.93  # theory: 0.906
    assert ds_acc > 0.98 and ds_acc - vote_acc > 0.06
    est = ds.fit.confusion
    assert est[0, 1, 1] > 0.97 and est[0, 0, 0] > 0.97
    assert np.all(np.abs(est[1:, [0, 1], [0, 1]] - 0.70) < 0.04)
    assert abs(ds.fit.prior[1] - np.mean(truth)) < 0.02
    assert ds.fit.converged and np.all(ds.source == "dawid-skene")


def test_dawid_skene_with_missing_labels_and_determinism():
    truth, matrix = _annotated(3000, [0.99, 0.70, 0.70], seed=2, missing=0.2)
    a = dawid_skene(matrix)
    b = dawid_skene(matrix.copy())
    assert np.array_equal(a.p_good, b.p_good) and a.n_iter == b.n_iter
    ds = merge(matrix, NAMES, method="dawid-skene", rule=VoteRule(min_votes=1))
    vote = merge(matrix, NAMES, rule=VoteRule(min_votes=1))
    decided = ds.labels >= 0
    assert np.mean(ds.labels[decided] == truth[decided]) > np.mean(vote.labels[vote.labels >= 0] == truth[vote.labels >= 0]) + 0.02
    nobody = (matrix < 0).all(axis=1)
    assert np.allclose(a.p_good[nobody], a.prior[1])
    assert np.all(ds.labels[nobody] == -1)


def test_dawid_skene_confidence_and_edge_cases():
    truth, matrix = _annotated(500, [0.9, 0.8, 0.7], seed=3)
    sure = merge(matrix, NAMES, method="dawid-skene", min_confidence=0.95)
    assert (sure.source == "uncertain").any()
    assert np.all(np.maximum(sure.p_good, 1 - sure.p_good)[sure.labels >= 0] >= 0.95)
    empty = dawid_skene(np.full((4, 3), -1, np.int8))
    assert np.allclose(empty.p_good, 0.5)
    with pytest.raises(ConfigError, match="--method must be one of"):
        merge(matrix, NAMES, method="mean")
    with pytest.raises(ConfigError, match="--min-confidence must be in"):
        merge(matrix, NAMES, min_confidence=0.3)


# -- the derived file ----------------------------------------------------------------------

def _label(store, ref, name, runs):
    with store.open(ref, name) as labels:
        for start, stop, value in runs:
            labels.set_range(start, stop, value)


def test_merge_writes_the_file_training_reads_and_remerging_updates_it(store, ref, tmp_path):
    _label(store, ref, "a", [(0, 100, 1), (100, 200, 0)])
    _label(store, ref, "b", [(0, 120, 1), (120, 200, 0)])
    _label(store, ref, "c", [(0, 80, 1)])
    [saved] = merge_and_save([(ref, store)])
    labels = load_merged_labels(ref.session_id, study=tmp_path)
    assert labels.dtype == np.int8 and labels.size == 200
    assert np.all(labels[:100] == 1) and np.all(labels[100:120] == -1) and np.all(labels[120:] == 0)
    side = json.loads(saved.json_path.read_text())
    assert side["method"] == "vote" and side["rule"]["min_votes"] == 2
    assert [d["name"] for d in side["annotators"]] == ["a", "b", "c"] and side["annotators"][2]["n_ops"] == 1
    assert side["counts"]["by_source"] == {"tie": 20, "unanimous": 180}
    header = saved.csv_path.read_text().splitlines()[0]
    assert header == "frame_index,label,source,votes_good,votes_bad"

    _label(store, ref, "c", [(80, 120, 0)])
    with pytest.warns(StaleLabelsWarning, match="annotator c changed labels"):
        load_merged_labels(ref.session_id, study=tmp_path)
    with pytest.raises(LabelError, match="out of date"):
        load_merged_labels(ref.session_id, study=tmp_path, on_stale="error")
    _label(store, ref, "d", [(0, 1, 1)])
    with pytest.warns(StaleLabelsWarning, match="annotator d has labels that were not merged"):
        load_merged_labels(ref.session_id, study=tmp_path)
    merge_and_save([(ref, store)])
    labels = load_merged_labels(ref.session_id, study=tmp_path)
    assert np.all(labels[100:120] == 0)


def test_adjudication_journals_enter_the_merge(store, ref, tmp_path):
    _label(store, ref, "a", [(0, 10, 1)])
    _label(store, ref, "b", [(0, 10, 0)])
    with store.open(ref, "chief", role="adjudicator") as adj:
        adj.set_range(0, 5, 1)
    assert store.names(ref.session_id) == ["a", "b"] and store.names(ref.session_id, "adjudicator") == ["chief"]
    [saved] = merge_and_save([(ref, store)])
    assert list(saved.result.labels[:10]) == [1] * 5 + [-1] * 5
    assert list(saved.result.source[:6]) == ["adjudicated"] * 5 + ["tie"]
    rows = saved.csv_path.read_text().splitlines()
    assert rows[0].endswith(",label_before_adjudication") and rows[1] == "0,1,adjudicated,1,1,undecided"
    assert saved.sidecar["adjudicators"][0]["name"] == "chief"
    [plain] = merge_and_save([(ref, store)], adjudicators=[])
    assert np.all(plain.result.labels[:10] == -1)


def test_tampered_or_missing_merge_is_refused(store, ref, tmp_path):
    with pytest.raises(LabelError, match="no merged labels"):
        load_merged_labels(ref.session_id, study=tmp_path)
    with pytest.raises(LabelError, match="has no labels yet"):
        merge_and_save([(ref, store)])
    _label(store, ref, "a", [(0, 10, 1)])
    [saved] = merge_and_save([(ref, store)], rule=VoteRule(min_votes=1))
    saved.csv_path.write_text(saved.csv_path.read_text().replace("0,1,", "0,0,", 1))
    with pytest.raises(LabelError, match="does not match merged.json"):
        load_merged_labels(ref.session_id, study=tmp_path)
    with pytest.raises(ConfigError, match="not a recording file"):
        load_merged_labels(ref.session_id)


def test_pooled_dawid_skene_over_recordings(store, ref, tmp_path):
    from usdemo.annotate import RecordingRef

    other = RecordingRef("7a7a7a7a-0000-4000-8000-000000000001", 50)
    _label(store, ref, "a", [(0, 100, 1), (100, 200, 0)])
    _label(store, ref, "b", [(0, 110, 1), (110, 200, 0)])
    _label(store, other, "a", [(0, 50, 1)])
    _label(store, other, "c", [(0, 25, 0), (25, 50, 1)])
    saved = merge_and_save([(ref, store), (other, store)], method="dawid-skene", rule=VoteRule(min_votes=1))
    assert [s.result.labels.size for s in saved] == [200, 50]
    ds = saved[1].sidecar["dawid_skene"]
    assert ds["pooled_over"] == [ref.session_id, other.session_id] and set(ds["annotators"]) == {"a", "b", "c"}
    assert [d["name"] for d in saved[1].sidecar["annotators"]] == ["a", "c"]
    assert np.all(load_merged_labels(other.session_id, study=tmp_path)[25:] == 1)
