"""Who may label a study, and in which role: the roster kept in the study's study.json.

Roles are explicit so that blinding does not rest on trust: an *annotator* votes (labels
frames blind); an *adjudicator* decides the frames the votes left open and never votes,
so no decision is made by someone whose own vote is in the count. Names come from the
roster, picked from a list; whoever sets up the study adds them (the OS user name is the
one offered first). A study made before rosters existed has none: it keeps working as it
did (anyone types a name) and is offered one.
"""

from __future__ import annotations

import getpass
from dataclasses import dataclass, field

from usdemo.annotate.store import validate_name
from usdemo.errors import UsdemoError

ANNOTATOR, ADJUDICATOR = "annotator", "adjudicator"


class RosterError(UsdemoError):
    """A roster change or a name the roster refuses."""


@dataclass
class Roster:
    annotators: list[str] = field(default_factory=list)
    adjudicators: list[str] = field(default_factory=list)

    @classmethod
    def from_record(cls, record: dict) -> Roster:
        try:
            roster = cls(list(record.get("annotators", [])), list(record.get("adjudicators", [])))
            for name in roster.annotators + roster.adjudicators:
                validate_name(name)
        except (AttributeError, TypeError, UsdemoError) as exc:
            raise RosterError(f"the study's roster is damaged ({exc}); fix \"roster\" in study.json or remove it") from None
        return roster

    def to_record(self) -> dict:
        return {"annotators": list(self.annotators), "adjudicators": list(self.adjudicators)}

    @property
    def names(self) -> list[str]:
        return self.annotators + self.adjudicators

    def role_of(self, name: str | None) -> str | None:
        if name in self.annotators:
            return ANNOTATOR
        if name in self.adjudicators:
            return ADJUDICATOR
        return None

    def add(self, name: str, role: str = ANNOTATOR) -> None:
        """Put ``name`` on the roster in ``role``; refuses a voter as adjudicator and the reverse."""
        name = validate_name(name.strip() if isinstance(name, str) else name)
        if role not in (ANNOTATOR, ADJUDICATOR):
            raise RosterError(f"role {role!r} is not 'annotator' or 'adjudicator'")
        held = self.role_of(name)
        if held == role:
            return
        if held is not None:
            raise RosterError(
                f"{name} is already on the roster as {held}: an adjudicator must not be one of the voters, "
                f"so one person cannot be both; pick another name for the {role}"
            )
        (self.annotators if role == ANNOTATOR else self.adjudicators).append(name)

    def check(self, name: str) -> str:
        """The role of ``name``; RosterError saying what to do if it is not on the roster."""
        role = self.role_of(name)
        if role is None:
            listed = ", ".join(self.names) or "nobody yet"
            raise RosterError(f"{name} is not on this study's roster ({listed}): pick your name from the list, or add it with Add…")
        return role


def default_name() -> str | None:
    """The OS user name if it can name a journal (offered when someone is added), else None."""
    try:
        return validate_name(getpass.getuser())
    except (UsdemoError, OSError, KeyError):
        return None
