"""The merged labels as a derived file that training reads, and the workflow that makes it.

``<labels>/<session_id>/merged.csv`` has one row per frame (label 1, 0 or undecided,
plus why); ``merged.json`` beside it records how it was made: method, rule, the
journals that went in (sha256 and op count), the Dawid-Skene estimates, the counts.
Merging again overwrites both (atomically); :func:`load_merged_labels` warns when a
journal changed after the merge, so training never uses stale labels unknowingly.
"""

from __future__ import annotations

import hashlib
import json
import os
import warnings
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from usdemo import __version__
from usdemo.annotate.csvio import read_merged_csv, write_merged_csv
from usdemo.annotate.edits import ABSENT
from usdemo.annotate.journal import LabelError, utc_now
from usdemo.annotate.merge import MergeResult, VoteRule, adjudicate, dawid_skene, merge
from usdemo.annotate.store import LabelStore, RecordingRef
from usdemo.errors import ConfigError

MERGED_CSV = "merged.csv"
MERGED_JSON = "merged.json"
SIDECAR_FORMAT = "usdemo-merged-labels"


class StaleLabelsWarning(UserWarning):
    """The merged labels predate a change to the labels they were merged from."""


@dataclass
class SavedMerge:
    ref: RecordingRef
    result: MergeResult
    csv_path: Path
    json_path: Path
    sidecar: dict


def _aligned(parts: list[tuple[list[str], np.ndarray]]) -> tuple[list[str], np.ndarray]:
    names: list[str] = []
    for ann, _ in parts:
        names.extend(a for a in ann if a not in names)
    blocks = []
    for ann, matrix in parts:
        block = np.full((matrix.shape[0], len(names)), ABSENT, dtype=np.int8)
        block[:, [names.index(a) for a in ann]] = matrix
        blocks.append(block)
    return names, np.concatenate(blocks)


def merge_and_save(
    items: list[tuple[RecordingRef, LabelStore]],
    method: str = "vote",
    rule: VoteRule | None = None,
    annotators: list[str] | None = None,
    adjudicators: list[str] | None = None,
    min_confidence: float = 0.5,
) -> list[SavedMerge]:
    """Merge each recording's labels and write its merged.csv + merged.json.

    ``annotators`` None means everyone who labelled the recording; ``adjudicators`` None
    means every adjudicator's decisions, [] none. Dawid-Skene is fitted once over all
    the recordings given (an annotator's reliability is a property of the person, and
    more frames estimate it better); the sidecar names the recordings it pooled.
    """
    rule = rule or VoteRule()
    if not items:
        raise ConfigError("give at least one recording to merge")
    inputs = []
    for ref, store in items:
        names, matrix = store.matrix(ref, annotators)
        if not names:
            raise LabelError(f"recording {ref.path or ref.session_id} has no labels yet in {store.root}; label it or import labels first")
        inputs.append((names, matrix))
    fit, fit_names, offsets = None, None, np.cumsum([0] + [m.shape[0] for _, m in inputs])
    if method == "dawid-skene":
        fit_names, pooled = _aligned(inputs)
        fit = dawid_skene(rule.effective(pooled))
    saved = []
    for k, ((ref, store), (names, matrix)) in enumerate(zip(items, inputs)):
        p_good = None if fit is None else fit.p_good[offsets[k]:offsets[k + 1]]
        result = merge(matrix, names, method, rule, min_confidence, p_good=p_good, fit=fit)
        adj_names = store.names(ref.session_id, "adjudicator") if adjudicators is None else list(adjudicators)
        if adj_names:
            _, decisions = store.matrix(ref, adj_names, role="adjudicator")
            result = adjudicate(result, decisions, adj_names)
        saved.append(_save(ref, store, result, annotators is None, fit_names, [r.session_id for r, _ in items], min_confidence))
    return saved


def _save(ref, store, result: MergeResult, all_annotators: bool, fit_names, pooled_over, min_confidence) -> SavedMerge:
    folder = store.folder(ref.session_id)
    csv_path, json_path = folder / MERGED_CSV, folder / MERGED_JSON
    extra = {"source": result.source, "votes_good": result.n_good, "votes_bad": result.n_bad}
    if result.p_good is not None:
        extra["p_good"] = result.p_good
    if result.before_adjudication is not None:
        extra["label_before_adjudication"] = np.where(result.before_adjudication == ABSENT, "undecided", result.before_adjudication.astype(str))
    write_merged_csv(csv_path, result.labels, extra)
    sidecar = {
        "format": SIDECAR_FORMAT,
        "version": 1,
        "session_id": ref.session_id,
        "n_frames": int(result.labels.size),
        "recording": ref.path.name if ref.path else "",
        "created": utc_now(),
        "usdemo_version": __version__,
        "method": result.method,
        "rule": result.rule.to_dict(),
        "min_confidence": min_confidence if result.method == "dawid-skene" else None,
        "annotators_selected": "all" if all_annotators else "explicit",
        "annotators": [store.digest(ref.session_id, n) for n in result.annotators],
        "adjudicators": [store.digest(ref.session_id, n, "adjudicator") for n in result.adjudicators],
        "counts": result.counts(),
        "dawid_skene": None if result.fit is None else {**result.fit.to_dict(fit_names), "pooled_over": pooled_over},
        "csv": {"file": MERGED_CSV, "sha256": hashlib.sha256(csv_path.read_bytes()).hexdigest()},
    }
    tmp = json_path.with_name(f".{json_path.name}.{os.getpid()}.tmp")
    tmp.write_text(json.dumps(sidecar, indent=2) + "\n", encoding="utf-8")
    os.replace(tmp, json_path)
    return SavedMerge(ref, result, csv_path, json_path, sidecar)


def stale_reasons(store: LabelStore, sidecar: dict) -> list[str]:
    """Why a merge result no longer matches the journals (empty when it is current)."""
    session_id = sidecar["session_id"]
    reasons = []
    for role, key in (("annotator", "annotators"), ("adjudicator", "adjudicators")):
        merged = {d["name"]: d for d in sidecar.get(key, [])}
        for name, old in merged.items():
            path = store.journal_path(session_id, name, role)
            if not path.exists():
                reasons.append(f"the labels of {role} {name} are gone")
            elif store.digest(session_id, name, role)["sha256"] != old["sha256"]:
                reasons.append(f"{role} {name} changed labels")
        if role == "adjudicator" or sidecar.get("annotators_selected") == "all":
            for name in sorted(set(store.names(session_id, role)) - set(merged)):
                reasons.append(f"{role} {name} has labels that were not merged")
    return reasons


def read_sidecar(store: LabelStore, session_id: str) -> dict:
    path = store.folder(session_id) / MERGED_JSON
    try:
        sidecar = json.loads(path.read_text(encoding="utf-8"))
    except FileNotFoundError:
        raise LabelError(f"no merged labels for recording {session_id} in {store.root}; run 'usdemo labels merge' on it") from None
    except (OSError, ValueError) as exc:
        raise LabelError(f"{path} is unreadable ({exc}); run 'usdemo labels merge' again") from None
    if not isinstance(sidecar, dict) or sidecar.get("format") != SIDECAR_FORMAT:
        raise LabelError(f"{path} is not a usdemo merged-labels file; run 'usdemo labels merge' again")
    problem = _sidecar_problem(sidecar)
    if problem:
        raise LabelError(f"{path} is damaged ({problem}); run 'usdemo labels merge' again")
    return sidecar


def _sidecar_problem(sidecar: dict) -> str:
    """What makes a sidecar with the right format tag unusable ('' when nothing)."""
    csv_entry = sidecar.get("csv")
    if not isinstance(sidecar.get("session_id"), str):
        return "no session_id"
    if not isinstance(sidecar.get("n_frames"), int) or isinstance(sidecar.get("n_frames"), bool) or sidecar["n_frames"] < 0:
        return "n_frames is not a count"
    if not isinstance(csv_entry, dict) or not all(isinstance(csv_entry.get(k), str) for k in ("file", "sha256")):
        return "no csv file and checksum"
    if Path(csv_entry["file"]).name != csv_entry["file"] or csv_entry["file"] in ("", ".", ".."):
        return "its csv file must be a name in the same folder"
    for key in ("annotators", "adjudicators"):
        entries = sidecar.get(key, [])
        if not isinstance(entries, list) or not all(
            isinstance(d, dict) and isinstance(d.get("name"), str) and isinstance(d.get("sha256"), str) for d in entries
        ):
            return f"{key} is not a list of names with checksums"
    return ""


def load_merged_labels(
    recording_or_session: str | os.PathLike,
    study: str | os.PathLike | None = None,
    on_stale: str = "warn",
) -> np.ndarray:
    """The merged labels for training: int8 per frame, 1 good, 0 unacceptable, -1 undecided.

    Give a recording path (its study defaults to its folder) or a session id with
    ``study``. ``on_stale`` is 'warn' (a :class:`StaleLabelsWarning`), 'error' or 'ignore'
    for labels changed since the merge.
    """
    if on_stale not in ("warn", "error", "ignore"):
        raise ValueError("on_stale must be 'warn', 'error' or 'ignore'")
    target = Path(recording_or_session)
    if target.suffix.lower() in (".h5", ".hdf5") or target.is_file():
        ref = RecordingRef.from_recording(target)
        store, session_id, n_frames = LabelStore.for_recording(target, study), ref.session_id, ref.n_frames
    elif study is not None:
        store, session_id, n_frames = LabelStore.for_study(study), str(recording_or_session), None
    else:
        raise ConfigError(f"{recording_or_session!r} is not a recording file; give a recording path, or a session id together with study=")
    sidecar = read_sidecar(store, session_id)
    csv_path = store.folder(session_id) / sidecar["csv"]["file"]
    try:
        digest = hashlib.sha256(csv_path.read_bytes()).hexdigest()
    except OSError:
        raise LabelError(f"{csv_path} is missing; run 'usdemo labels merge' again") from None
    if digest != sidecar["csv"]["sha256"]:
        raise LabelError(f"{csv_path} does not match {MERGED_JSON} (edited by hand?); run 'usdemo labels merge' again")
    labels = read_merged_csv(csv_path)
    expected = sidecar["n_frames"] if n_frames is None else n_frames
    if labels.size != expected or sidecar["n_frames"] != expected:
        raise LabelError(f"{csv_path} has {labels.size} frames but the recording has {expected}; run 'usdemo labels merge' again")
    if on_stale != "ignore":
        reasons = stale_reasons(store, sidecar)
        if reasons:
            message = f"merged labels of {session_id} are out of date ({'; '.join(reasons)}); run 'usdemo labels merge' again"
            if on_stale == "error":
                raise LabelError(message)
            warnings.warn(message, StaleLabelsWarning, stacklevel=2)
    return labels
