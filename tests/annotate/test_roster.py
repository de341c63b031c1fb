"""The study's roster: roles, the voter/adjudicator rule, saving it in study.json, old studies."""

from __future__ import annotations

import json

import pytest

from usdemo.annotate.roster import ADJUDICATOR, ANNOTATOR, Roster, RosterError, default_name
from usdemo.errors import UsdemoError
from usdemo.study import Study


def test_roles_and_the_rule_that_an_adjudicator_does_not_vote():
    roster = Roster()
    roster.add("alice")
    roster.add("carol", ADJUDICATOR)
    roster.add("alice")  # again: nothing changes
    assert roster.annotators == ["alice"] and roster.adjudicators == ["carol"]
    assert roster.role_of("alice") == ANNOTATOR and roster.role_of("carol") == ADJUDICATOR and roster.role_of("x") is None
    with pytest.raises(RosterError, match="must not be one of the voters"):
        roster.add("alice", ADJUDICATOR)
    with pytest.raises(RosterError, match="not on this study's roster"):
        roster.check("mallory")
    with pytest.raises(UsdemoError, match="not allowed"):
        roster.add("Carol Smith")
    assert default_name() is None or Roster().add(default_name()) is None


def test_the_roster_is_kept_in_study_json_and_old_studies_have_none(tmp_path):
    study = Study.open(tmp_path / "s")
    assert study.roster() is None  # made without one: keeps working
    study.save_roster(Roster(["alice", "bob"], ["carol"]))
    info = json.loads((study.root / "study.json").read_text())
    assert info["format"] == "usdemo.study" and info["roster"] == {"annotators": ["alice", "bob"], "adjudicators": ["carol"]}
    assert Study.open(study.root, create=False).roster() == Roster(["alice", "bob"], ["carol"])
    info["roster"] = {"annotators": ["bad name"]}
    (study.root / "study.json").write_text(json.dumps(info))
    with pytest.raises(RosterError, match="roster is damaged"):
        study.roster()
