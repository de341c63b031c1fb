"""Who labels, in the Annotate tab: the name picked from the study's roster, and adding to it.

A refused name leaves nobody labelling: the previous person's labels disappear from
the screen, the keys do nothing and the tab says why, until a name is accepted. While
a new name is typed the previous person's labels are already out of sight, so nobody
labels into somebody else's journal by mistake. The roster itself, and the rules of
the roles, are Qt-free in :mod:`usdemo.annotate.roster` and the workspace.
"""

from __future__ import annotations

from PySide6.QtCore import Qt
from PySide6.QtWidgets import QInputDialog

from usdemo.annotate import validate_name
from usdemo.annotate.roster import ADJUDICATOR, ANNOTATOR, default_name
from usdemo.errors import UsdemoError


class PeopleMixin:
    """The AnnotateTab's methods about who is labelling (they use the tab's widgets)."""

    def set_annotator(self, name: str) -> bool:
        """Say who you are; your labels of the open recording are opened under that name.

        A name that is refused leaves nobody labelling (the keys do nothing) until a good
        one is given: labels must never go into somebody else's journal."""
        name = (name or "").strip()
        if name and name == self.annotator:
            return True
        self.set_review_mode(False)
        self.keys.release_hold()
        self.player.pause()
        if not name:
            self._nobody("nobody is labelling: pick your name above to start")
            return False
        try:
            validate_name(name)
            if self.workspace.roster is not None:
                self.workspace.roster.check(name)
        except UsdemoError as exc:
            self._nobody(f"{exc}. Nobody is labelling until a name is accepted.")
            return False
        try:
            said = self.workspace.set_annotator(name, cursor=self._wanted)
        except UsdemoError as exc:  # the name is taken, but its journal could not be opened
            said = None
            self.say(str(exc), error=True)
        if self.name_edit.text() != name:
            self.name_edit.setText(name)
        if self.ref is not None:
            self._set_lanes()
            if said is not None:
                self.say(said)
                self._show_cursor(self._own.cursor)
        self.refresh_recordings()
        if self.workspace.is_adjudicator and self.ref is not None:
            self.set_review_mode(True)  # an adjudicator only decides: straight to what to decide
        return True

    def _nobody(self, why: str) -> None:
        """Nobody labels any more: hide the last person's labels and say why."""
        self.workspace.clear_annotator()
        if self.ref is not None:
            self._set_lanes()
            self._describe(self._wanted)
        self._update_progress()
        self.say(why, error=True)
        self.refresh_recordings()

    def _name_typed(self, text: str) -> None:
        """A new name is being typed: the previous person's labels go out of sight at once."""
        if self.annotator is not None and text.strip() != self.annotator:
            self.set_review_mode(False)
            self.keys.release_hold()
            self.player.pause()
            self.workspace.clear_annotator()
            if self.ref is not None:
                self._set_lanes()
                self._describe(self._wanted)
            self.say("press Enter when your name is typed: nobody is labelling until then")

    def _fill_names(self) -> None:
        roster = self.workspace.roster
        self.name_box.blockSignals(True)
        text = self.name_edit.text()
        self.name_box.clear()
        if roster is not None:
            for name in roster.annotators:
                self.name_box.addItem(name)
            for name in roster.adjudicators:
                self.name_box.addItem(f"{name}")
                self.name_box.setItemData(self.name_box.count() - 1, "adjudicator: decides disagreements, does not vote", Qt.ItemDataRole.ToolTipRole)
        self.name_edit.setText(text)
        self.name_box.blockSignals(False)
        self.name_edit.setPlaceholderText("pick your name" if roster is not None else "your name")

    def add_to_roster(self, name: str, role: str = ANNOTATOR) -> bool:
        """Put a person on the study's roster (making the roster if the study has none)."""
        try:
            said = self.workspace.add_to_roster(name, role)
        except UsdemoError as exc:
            self.say(str(exc), error=True)
            return False
        self._fill_names()
        self.say(said)
        return True

    def _add_dialog(self) -> None:
        roles = ["annotator (votes, blind)", "adjudicator (decides disagreements, does not vote)"]
        role, ok = QInputDialog.getItem(self, "Add to the study's roster", "Role", roles, 0, False)
        if not ok:
            return
        name, ok = QInputDialog.getText(self, "Add to the study's roster", "Name (letters, digits, '.', '_' or '-')",
                                        text=default_name() or "")
        if ok and name.strip():
            self.add_to_roster(name.strip(), ADJUDICATOR if role.startswith("adjudicator") else ANNOTATOR)

