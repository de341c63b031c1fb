"""Frame labels: the crash-safe label store, merging, agreement (no Qt).

- :class:`LabelStore` / :class:`AnnotatorLabels`: one append-only journal per person and
  recording, with undo/redo recorded in it (``store``, ``journal``, ``edits``);
- :class:`AnnotationSession`: cursor, range selection and hold-to-label for the GUI;
- :class:`AnnotationWorkspace`: who labels which recording, blind or in review (``workspace``);
- ``review``: everyone's labels of one recording and the disagreements to adjudicate;
- :func:`merge` (vote or Dawid-Skene), :func:`adjudicate`, :func:`merge_and_save` and
  :func:`load_merged_labels`, which training uses;
- :func:`agreement_report` / :func:`pooled_report`: kappas, alpha, AC1, disagreements.

See docs/annotation.md.
"""

from usdemo.annotate.agreement import (
    agreement_report,
    cohen_kappa,
    fleiss_kappa,
    gwet_ac1,
    krippendorff_alpha,
    pooled_report,
    raw_agreement,
)
from usdemo.annotate.csvio import read_label_csv, write_label_csv, write_merged_csv
from usdemo.annotate.edits import ABSENT, BAD, GOOD, Edit, LabelHistory, runs_of
from usdemo.annotate.journal import JournalWarning, LabelError, read_journal
from usdemo.annotate.merge import UNDECIDED, DawidSkeneFit, MergeResult, VoteRule, adjudicate, dawid_skene, merge
from usdemo.annotate.merged import StaleLabelsWarning, load_merged_labels, merge_and_save, read_sidecar, stale_reasons
from usdemo.annotate.session import AnnotationSession
from usdemo.annotate.store import AnnotatorLabels, Event, LabelStore, RecordingRef, open_labels, validate_name
from usdemo.annotate.workspace import AnnotationWorkspace  # noqa: E402  (needs the names above)

__all__ = [
    "ABSENT", "BAD", "GOOD", "UNDECIDED",
    "AnnotationSession", "AnnotationWorkspace", "AnnotatorLabels", "DawidSkeneFit", "Edit", "Event", "JournalWarning",
    "LabelError", "LabelHistory", "LabelStore", "MergeResult", "RecordingRef", "StaleLabelsWarning",
    "VoteRule", "adjudicate", "agreement_report", "cohen_kappa", "dawid_skene", "fleiss_kappa",
    "gwet_ac1", "krippendorff_alpha", "load_merged_labels", "merge", "merge_and_save", "open_labels",
    "pooled_report", "raw_agreement", "read_journal", "read_label_csv", "read_sidecar", "runs_of",
    "stale_reasons", "validate_name", "write_label_csv", "write_merged_csv",
]
