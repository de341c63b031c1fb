"""Train/validation splits. By subject by default: neighbouring frames of one scan are
near copies, so a random frame split puts the same images on both sides (it is offered,
and every output built on it says "leaky")."""

from __future__ import annotations

import dataclasses

import numpy as np
from sklearn.model_selection import GroupKFold

from usdemo.errors import ConfigError

SPLITS = ("subject", "random", "none")


@dataclasses.dataclass(frozen=True)
class Split:
    train: np.ndarray  # row indices
    val: np.ndarray
    kind: str  # "subject", "random" or "none"
    val_subjects: tuple[str, ...] = ()
    test: np.ndarray = dataclasses.field(default_factory=lambda: np.zeros(0, dtype=np.int64))  # reported once
    test_subjects: tuple[str, ...] = ()

    @property
    def leaky(self) -> bool:
        return self.kind == "random"

    def describe(self, subjects: np.ndarray) -> dict:
        return {
            "kind": self.kind,
            "leaky": self.leaky,
            "train_subjects": sorted(set(subjects[self.train].tolist())),
            "val_subjects": sorted(set(subjects[self.val].tolist())),
            "n_train": int(len(self.train)),
            "n_val": int(len(self.val)),
            "test_subjects": sorted(set(subjects[self.test].tolist())),
            "n_test": int(len(self.test)),
        }


def subject_holdout(subjects: np.ndarray, val_subject: str | None = None) -> Split:
    """Hold one subject out for validation: ``val_subject``, else the last in sorted order."""
    subjects = np.asarray(subjects, dtype=object)
    names = sorted(set(subjects.tolist()))
    if len(names) < 2:
        raise ConfigError(
            f"all labelled frames come from one subject ({names[0] if names else '-'}); a per-subject split needs two: "
            "add recordings of another subject, or ask for split='random' (leaky) or split='none'"
        )
    held = names[-1] if val_subject is None else str(val_subject)
    if held not in names:
        raise ConfigError(f"validation subject {held!r} is not in the data; the subjects are {', '.join(names)}")
    is_val = subjects == held
    return Split(np.flatnonzero(~is_val), np.flatnonzero(is_val), "subject", (held,))


def names_list(value) -> tuple[str, ...]:
    """Subject names from None, a comma-separated string or a sequence."""
    if value is None:
        return ()
    if isinstance(value, str):
        return tuple(v.strip() for v in value.split(",") if v.strip())
    return tuple(str(v) for v in value)


def subject_split(subjects: np.ndarray, val_subjects=None, test_subjects=None) -> Split:
    """Train / validation (chooses the checkpoint) / test (reported once), by subject.

    ``val_subjects`` default: the last training subject in sorted order.
    """
    subjects = np.asarray(subjects, dtype=object)
    names = sorted(set(subjects.tolist()))
    test = names_list(test_subjects)
    val = names_list(val_subjects)
    unknown = [n for n in (*test, *val) if n not in names]
    if unknown:
        raise ConfigError(f"subject(s) {', '.join(unknown)} are not in the data; the subjects are {', '.join(names)}")
    if set(test) & set(val):
        raise ConfigError(f"subject(s) {', '.join(sorted(set(test) & set(val)))} cannot be both validation and test subjects")
    rest = [n for n in names if n not in test]
    if not val:
        if len(rest) < 2:
            raise ConfigError("a per-subject split needs at least two subjects besides the test subjects: "
                              "add recordings of another subject, or ask for split='random' (leaky) or split='none'")
        val = (rest[-1],)
    if len([n for n in rest if n not in val]) < 1:
        raise ConfigError("no subject is left to train on: choose fewer validation or test subjects")
    is_val, is_test = np.isin(subjects, val), np.isin(subjects, test)
    return Split(np.flatnonzero(~is_val & ~is_test), np.flatnonzero(is_val), "subject", tuple(val),
                 np.flatnonzero(is_test), tuple(test))


def kfold_with_validation(subjects: np.ndarray, k: int = 5, val_share: float = 0.2, seed: int = 0) -> list[Split]:
    """Grouped k-fold by subject; in each fold a share of the *training* subjects is
    set aside to choose the checkpoint, and the fold's own subjects are the test set."""
    subjects = np.asarray(subjects, dtype=object)
    out = []
    for i, fold in enumerate(subject_kfold(subjects, k)):
        train_names = sorted(set(subjects[fold.train].tolist()))
        rng = np.random.default_rng([int(seed), i, 0x5A1])
        n_val = min(max(1, int(round(val_share * len(train_names)))), len(train_names) - 1)
        val = sorted(rng.choice(train_names, size=n_val, replace=False).tolist())
        out.append(subject_split(subjects, val, fold.val_subjects))
    return out


def leave_one_subject_out(subjects: np.ndarray) -> list[Split]:
    """One split per subject, that subject held out (in sorted order)."""
    names = sorted(set(np.asarray(subjects, dtype=object).tolist()))
    return [subject_holdout(subjects, name) for name in names]


def subject_kfold(subjects: np.ndarray, k: int) -> list[Split]:
    """k folds by subject (sklearn GroupKFold): no subject is on both sides of any fold."""
    subjects = np.asarray(subjects, dtype=object)
    n_groups = len(set(subjects.tolist()))
    if not 2 <= k <= n_groups:
        raise ConfigError(f"k-fold by subject needs 2 <= k <= number of subjects ({n_groups}), got k={k}")
    folds = []
    for train, val in GroupKFold(n_splits=k).split(np.zeros(len(subjects)), groups=subjects):
        folds.append(Split(np.sort(train), np.sort(val), "subject", tuple(sorted(set(subjects[val].tolist())))))
    return folds


def random_frames(n: int, val_fraction: float, seed: int) -> Split:
    """A random frame split: leaky, only on request."""
    if not 0.0 < val_fraction < 1.0:
        raise ConfigError(f"val_fraction must be between 0 and 1, got {val_fraction}")
    order = np.random.default_rng(seed).permutation(n)
    n_val = max(1, int(round(n * val_fraction)))
    return Split(np.sort(order[n_val:]), np.sort(order[:n_val]), "random")


def make_split(subjects: np.ndarray, kind: str = "subject", val_subject: str | None = None,
               val_fraction: float = 0.2, seed: int = 0, test_subjects=None) -> Split:
    if kind == "subject":
        if test_subjects or (isinstance(val_subject, str) and "," in val_subject):
            return subject_split(subjects, val_subject, test_subjects)
        return subject_holdout(subjects, val_subject)
    if kind == "random":
        return random_frames(len(subjects), val_fraction, seed)
    if kind == "none":
        return Split(np.arange(len(subjects)), np.zeros(0, dtype=np.int64), "none")
    raise ConfigError(f"unknown split {kind!r}: choose one of {', '.join(SPLITS)}")
