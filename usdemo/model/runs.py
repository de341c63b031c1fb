"""The model runs of a study, and what training can use (no Qt; the Model tab and scripts read it).

- :func:`recording_statuses`: every recording of the study with where its labels come
  from (the annotators' merge, the phantom's truth, or none) and how many frames are
  good, bad or undecided; unlabelled recordings are left out of training.
- :func:`list_runs` / :class:`RunSummary`: the ``runs/`` folder as a table (settings,
  history from ``metrics.csv``, the best model's report), :func:`compare_runs`.
- :func:`train_job`: ``fit`` with the errors a researcher can cause turned into one line
  that says what to do (out of memory included); :func:`evaluation_job`: ``evaluate``
  whose report is kept in the run folder with its ROC curve.
"""

from __future__ import annotations

import csv
import dataclasses
import datetime as _dt
import json
import math
import re
import time
import warnings
from collections import defaultdict
from pathlib import Path

import numpy as np

from usdemo.errors import ConfigError, UsdemoError
from usdemo.jobs import Progress

EVALUATIONS = "evaluations"  # RUN/evaluations/eval-<time>.json, written by evaluation_job


# -- recordings and their labels ----------------------------------------------------------------
@dataclasses.dataclass(frozen=True)
class RecordingStatus:
    path: Path
    subject: str
    n_frames: int
    source: str  # "merged", "phantom" (the simulation's truth), "none", "unreadable"
    good: int = 0
    bad: int = 0
    undecided: int = 0
    annotators: int = 0  # journals in the study's labels/ for this recording
    note: str = ""

    @property
    def usable(self) -> bool:
        return self.source in ("merged", "phantom") and self.good + self.bad > 0

    def describe(self) -> str:
        if self.source == "unreadable":
            return f"left out: {self.note}"
        who = f", {self.annotators} annotators" if self.annotators else ""
        if self.source == "none":
            return f"left out: no labels{who}; label it in the Annotate tab and merge"
        what = "merged" if self.source == "merged" else "phantom truth, no annotators yet"
        return f"{what}{who}: {self.good} good / {self.bad} bad / {self.undecided} undecided"


def recording_statuses(study) -> list[RecordingStatus]:
    """The study's recordings, in study order, each with its label status."""
    from usdemo.annotate.store import LabelStore
    from usdemo.model.data import frame_labels
    from usdemo.recording import Recording

    store = LabelStore.for_study(study.root)
    out = []
    for path in study.recordings():
        try:
            with Recording.open(path) as rec, warnings.catch_warnings():
                warnings.simplefilter("ignore")  # stale merges say so in the Annotate tab
                subject, n, session = str(rec.subject), int(rec.n_frames), str(rec.session_id)
                annotators = len(store.names(session))
                try:
                    values, source = frame_labels(rec, path, "auto", study.root)
                except UsdemoError:
                    out.append(RecordingStatus(path, subject, n, "none", annotators=annotators))
                    continue
        except UsdemoError as exc:
            out.append(RecordingStatus(path, "?", 0, "unreadable", note=str(exc)))
            continue
        values = np.asarray(values)
        out.append(RecordingStatus(path, subject, n, "merged" if source == "merged" else "phantom",
                                   int((values == 1).sum()), int((values == 0).sum()),
                                   int(((values != 0) & (values != 1)).sum()), annotators))
    return out


def by_subject(statuses: list[RecordingStatus]) -> dict[str, list[RecordingStatus]]:
    groups: dict[str, list[RecordingStatus]] = defaultdict(list)
    for s in statuses:
        groups[s.subject].append(s)
    return dict(sorted(groups.items()))


def training_data(statuses: list[RecordingStatus], split: str) -> list[str]:
    """The recordings training uses; a clear error when they cannot make the chosen split."""
    usable = [s for s in statuses if s.usable]
    if not usable:
        raise ConfigError("no labelled recordings in this study: record or simulate some, label them in the "
                          "Annotate tab and merge the labels")
    subjects = {s.subject for s in usable}
    if split in ("subject", "kfold") and len(subjects) < 2:
        raise ConfigError(f"all labelled recordings are of one subject ({next(iter(subjects))}); a per-subject split "
                          "needs two: add recordings of another subject")
    if split == "kfold" and len(subjects) < 3:
        raise ConfigError(f"k-fold by subject needs three subjects (train, checkpoint choice, test); the labelled "
                          f"recordings have {len(subjects)}: add recordings of another subject, or hold out one subject")
    return [str(s.path) for s in usable]


def devices_present() -> list[str]:
    """The training devices this machine has: cpu, then every CUDA GPU, then Apple's MPS."""
    import torch

    found = ["cpu"] + [f"cuda:{i}" for i in range(torch.cuda.device_count())]
    mps = getattr(torch.backends, "mps", None)
    if mps is not None and mps.is_available():
        found.append("mps")
    return found


# -- runs -------------------------------------------------------------------------------------
def _number(text: str):
    try:
        value = float(text)
    except (TypeError, ValueError):
        return text
    return int(value) if value.is_integer() and "." not in str(text) and "e" not in str(text) else value


def read_history(run: Path) -> list[dict]:
    """The rows of ``metrics.csv`` (one per finished epoch), numbers as numbers."""
    path = Path(run) / "metrics.csv"
    if not path.is_file():
        return []
    with path.open(newline="") as fh:
        return [{k: _number(v) for k, v in row.items() if v not in ("", None)} for row in csv.DictReader(fh)]


def _json(path: Path) -> dict:
    try:
        return json.loads(path.read_text())
    except (OSError, ValueError):
        return {}


@dataclasses.dataclass
class RunSummary:
    path: Path
    config: dict
    split: dict
    history: list[dict]
    report: dict  # the best model scored on the validation subjects (report.json), {} until finished
    label: str = ""  # the folder under runs/ (k-fold runs: "<run>/fold-NN-<subject>")

    @property
    def name(self) -> str:
        return self.label or self.path.name

    @property
    def finished(self) -> bool:
        return bool(self.report) or ((self.path / "best.pt").is_file() and (self.path / "guide_sets.npz").is_file())

    @property
    def checkpoint(self) -> Path | None:
        for name in ("best.pt", "last.pt"):
            if (self.path / name).is_file():
                return self.path / name
        return None

    def settings(self) -> dict:
        c = self.config
        size = c.get("image_size") or {"small": 64}.get(c.get("backbone"), 224)
        warm = 0 if c.get("init_from") else (c.get("warm_start_epochs") if c.get("warm_start_epochs") is not None
                                             else c.get("epochs"))
        legacy = "branch_lr_scale" not in c  # saved before the branch had its own rate
        return {"variant": c.get("variant"), "backbone": c.get("backbone"), "image size": size,
                "warm epochs": warm, "epochs": c.get("epochs"), "lr": c.get("lr"),
                "branch lr scale": 1.0 if legacy else c.get("branch_lr_scale"), "batch": c.get("batch_size"),
                "split": c.get("split"), "validation": ", ".join(self.split.get("val_subjects", [])) or "-",
                "test": ", ".join(self.split.get("test_subjects", [])) or "-",
                "seed": c.get("seed"), "pretrained": Path(c["pretrained"]).name if c.get("pretrained") else "-"}

    def test(self) -> dict:
        """The chosen model on the held-out test subjects (scored once), {} when the run had none."""
        t = self.report.get("test") or {}
        return {k: t.get(k) for k in ("accuracy", "balanced_accuracy", "roc_auc", "f1")}

    def sensitivity(self) -> dict:
        """The chosen model's pose/force sensitivity (usdemo.model.sensitivity), from report.json:
        ``sensitivity``, ``spread``, ``ratio`` (None each when the run predates the figure),
        ``flat`` (True: guidance refuses it; None: unknown) and ``line``, one sentence."""
        from usdemo.model.sensitivity import describe, is_flat

        figure = self.report.get("sensitivity") or {}
        out = {k: figure.get(k) for k in ("sensitivity", "spread", "ratio")}
        out["flat"] = is_flat(figure)
        out["line"] = describe(figure)
        return out

    def best(self) -> dict:
        """The best model's validation metrics (report.json), else the newest epoch's."""
        if "balanced_accuracy" in self.report:
            return {k: self.report.get(k) for k in ("accuracy", "balanced_accuracy", "roc_auc", "f1")}
        last = self.history[-1] if self.history else {}
        return {k: last.get("val_" + k) for k in ("accuracy", "balanced_accuracy", "roc_auc", "f1")}

    def status(self) -> str:
        done = len(self.history)
        if self.finished:
            return f"finished, {done} epochs"
        return f"{done} epoch(s) so far; resume from last.pt" if (self.path / "last.pt").is_file() else "no epoch yet"

    def evaluations(self) -> list[Path]:
        return sorted((self.path / EVALUATIONS).glob("eval-*.json"))


def read_run(path: Path) -> RunSummary:
    path = Path(path)
    return RunSummary(path, _json(path / "config.json"), _json(path / "split.json"), read_history(path),
                      _json(path / "report.json"))


def list_runs(runs_dir: Path) -> list[RunSummary]:
    """Every training run under ``runs_dir`` (folders with config.json), newest first; ablations' own
    runs are listed with their ablation (:func:`list_ablations`)."""
    runs_dir = Path(runs_dir)
    if not runs_dir.is_dir():
        return []
    ablations = [a.path for a in list_ablations(runs_dir)]
    found = [p.parent for p in runs_dir.rglob("config.json")
             if not any(a in p.parents for a in ablations)]
    runs = []
    for p in found:
        run = read_run(p)
        run.label = p.relative_to(runs_dir).as_posix()
        runs.append(run)
    return sorted(runs, key=lambda r: (r.path / "config.json").stat().st_mtime, reverse=True)


def latest_run(runs_dir: Path) -> RunSummary | None:
    runs = [r for r in list_runs(runs_dir) if r.checkpoint is not None and r.config.get("variant") != "image"]
    return runs[0] if runs else None


def new_run_dir(runs_dir: Path, label: str, when: _dt.datetime | None = None) -> Path:
    """``runs/<label>-<YYYYmmdd-HHMMSS>[-N]``: a folder no run uses yet."""
    when = when or _dt.datetime.now()
    stem = f"{re.sub(r'[^A-Za-z0-9_-]+', '-', label).strip('-') or 'run'}-{when:%Y%m%d-%H%M%S}"
    path, n = Path(runs_dir) / stem, 1
    while path.exists():
        n += 1
        path = Path(runs_dir) / f"{stem}-{n}"
    return path


def compare_runs(a: RunSummary, b: RunSummary) -> list[tuple[str, str, str, str]]:
    """(what, A, B, B - A) rows: every setting, then the best model's validation metrics."""
    rows = []
    sa, sb = a.settings(), b.settings()
    for key in sa:
        rows.append((key, _fmt(sa[key]), _fmt(sb[key]), "" if sa[key] == sb[key] else "differs"))
    ma, mb = a.best(), b.best()
    for key in ma:
        x, y = ma[key], mb[key]
        diff = f"{y - x:+.3f}" if _finite(x) and _finite(y) else ""
        rows.append((f"val {key.replace('_', ' ')}", _fmt(x), _fmt(y), diff))
    na, nb = a.sensitivity(), b.sensitivity()
    for key, what in (("sensitivity", "pose/force sensitivity"), ("spread", "logit spread"),
                      ("ratio", "sensitivity / spread")):
        x, y = na[key], nb[key]
        diff = f"{y - x:+.3f}" if _finite(x) and _finite(y) else ""
        rows.append((what, _fmt(x), _fmt(y), diff))
    rows.append(("epochs trained", str(len(a.history)), str(len(b.history)), ""))
    return rows


def _finite(v) -> bool:
    return isinstance(v, (int, float)) and math.isfinite(v)


def _fmt(v) -> str:
    if v is None:
        return "-"
    if isinstance(v, float):
        return f"{v:.3f}" if math.isfinite(v) and abs(v) >= 1e-2 else f"{v:.3g}"
    return str(v)


# -- ablations ----------------------------------------------------------------------------------
@dataclasses.dataclass
class AblationSummary:
    path: Path
    doc: dict  # ablation.json

    @property
    def chart(self) -> Path | None:
        png = self.path / "ablation.png"
        return png if png.is_file() else None


def list_ablations(runs_dir: Path) -> list[AblationSummary]:
    found = [AblationSummary(p.parent, _json(p)) for p in Path(runs_dir).rglob("ablation.json")]
    return sorted(found, key=lambda a: (a.path / "ablation.json").stat().st_mtime, reverse=True)


# -- jobs -------------------------------------------------------------------------------------
def _out_of_memory(exc: BaseException) -> bool:
    return isinstance(exc, MemoryError) or "out of memory" in str(exc).lower()


def train_job(cfg, stop=None):
    """``usdemo.model.fit`` as the Model tab runs it: an out-of-memory failure becomes a line that says what to do."""
    from usdemo.model.train import fit

    try:
        return (yield from fit(cfg, stop))
    except UsdemoError:
        raise
    except (RuntimeError, MemoryError) as exc:
        if not _out_of_memory(exc):
            raise
        raise ConfigError(f"out of memory training {cfg.backbone} at {cfg.input_size}px with batch {cfg.batch_size}: "
                          "lower the batch size or the image size, or choose the small backbone") from None


def roc_points(labels, p_good) -> dict:
    """The ROC curve (sklearn.metrics.roc_curve) as lists; empty when only one class is present."""
    from sklearn.metrics import roc_curve

    labels, p_good = np.asarray(labels), np.asarray(p_good)
    if len(np.unique(labels)) < 2:
        return {"fpr": [], "tpr": []}
    fpr, tpr, _ = roc_curve(labels, p_good)
    return {"fpr": np.round(fpr, 5).tolist(), "tpr": np.round(tpr, 5).tolist()}


def evaluation_job(run: Path, recordings: list[str], device: str = "auto", stop=None):
    """Score a run's best model on chosen recordings; the report (with its ROC curve) is
    returned and kept as ``RUN/evaluations/eval-<time>.json``."""
    from usdemo.model.evaluate import evaluate
    from usdemo.model.metrics import jsonable

    summary = read_run(run)
    if summary.checkpoint is None:
        raise ConfigError(f"run {summary.name} has no checkpoint yet: train it first")
    if not recordings:
        raise ConfigError("choose at least one labelled recording to evaluate on")
    report = yield from evaluate(summary.checkpoint, recordings, device=device, num_workers=0, stop=stop,
                                 with_scores=True)
    if report is None:
        return None
    scores = report.pop("scores")
    report["roc"] = roc_points(scores["label"], scores["p_good"])
    report["evaluated"] = [str(Path(r).name) for r in recordings]
    folder = Path(run) / EVALUATIONS
    folder.mkdir(exist_ok=True)
    path = folder / f"eval-{_dt.datetime.now():%Y%m%d-%H%M%S-%f}.json"
    path.write_text(json.dumps(jsonable(report), indent=1))
    report["path"] = str(path)
    return report


class TrainingClock:
    """Progress over the whole training (every stage), its ETA and samples/s, from the job's records."""

    def __init__(self, total_epochs: int, batch_size: int, now=time.monotonic):
        self.total_epochs, self.batch_size, self.now = max(1, int(total_epochs)), int(batch_size), now
        self.t0 = now()
        self.epochs_done = 0
        self.fraction = 0.0
        self._epoch_start: tuple[tuple, float] | None = None
        self.samples_per_s = math.nan

    def update(self, record) -> None:
        if record.kind == "epoch":
            self.epochs_done += 1
            self.fraction = min(1.0, self.epochs_done / self.total_epochs)
            self._epoch_start = None
        elif record.kind == "step" and record.steps:
            key = (record.stage, record.epoch)
            if self._epoch_start is None or self._epoch_start[0] != key:
                self._epoch_start = (key, self.now(), record.step)
            _, t_start, first = self._epoch_start
            elapsed = self.now() - t_start
            if record.step > first and elapsed > 0:
                self.samples_per_s = (record.step - first) * self.batch_size / elapsed
            self.fraction = min(1.0, (self.epochs_done + record.step / record.steps) / self.total_epochs)

    @property
    def eta_s(self) -> float:
        elapsed = self.now() - self.t0
        if self.fraction <= 0:
            return math.nan
        return elapsed * (1.0 - self.fraction) / self.fraction

    def describe(self) -> str:
        eta = self.eta_s
        parts = [f"{100 * self.fraction:.0f}%"]
        if math.isfinite(eta):
            parts.append(f"about {eta:.0f} s left" if eta < 120 else f"about {eta / 60:.0f} min left")
        if math.isfinite(self.samples_per_s):
            parts.append(f"{self.samples_per_s:.0f} samples/s")
        return ", ".join(parts)


def kfold_job(base, folds: int = 5, stop=None):
    """k-fold by subject: in each fold the fold's subjects are the test set (scored once, at the end) and
    some of the other subjects choose the checkpoint (usdemo.model.ablation.make_folds); a run per fold
    under ``base.out/fold-NN-<test subjects>``, the frames read once; returns the FitResults."""
    from usdemo.model.ablation import _tagged, make_folds
    from usdemo.model.train import fit, prepare_data

    if not base.out:
        raise ConfigError("k-fold training needs an output folder")
    base = base.replace(split="subject").validated()
    prepared = yield from prepare_data(base)
    folds = make_folds(prepared.frames.subject, "kfold", folds, base.seed)
    results = []
    for k, fold in enumerate(folds):
        held = "+".join(fold.test_subjects)
        cfg = base.replace(val_subject=",".join(fold.val_subjects), test_subjects=",".join(fold.test_subjects),
                           out=str(Path(base.out) / f"fold-{k + 1:02d}-{held}"))
        result = yield from _tagged(fit(cfg, stop, prepared), f"fold {k + 1}/{len(folds)}")
        results.append(result)
        if result.stopped:
            break
    yield Progress("done", message=f"{len(results)} of {len(folds)} folds trained", result=results)
    return results
