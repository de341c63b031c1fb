"""A whole simulated study (``usdemo simulate-study``): one recording per subject, the
simulated annotators' journals and the merged labels, ready for ``usdemo train DIR``.

A job in the one job protocol (usdemo/jobs.py): it yields Progress records, honours a
stop flag between frames and returns a :class:`StudyResult`. A stopped or failed
subject leaves no half-written recording behind.
"""

from __future__ import annotations

import dataclasses
from pathlib import Path

from usdemo.errors import ConfigError
from usdemo.jobs import Progress, should_stop

MAX_SUBJECTS = 999


@dataclasses.dataclass
class StudyResult:
    root: str
    recordings: list[str]
    annotators: list[str]
    good_share: dict  # pseudonym -> share of frames the phantom calls good
    merged_good_share: dict  # pseudonym -> share of frames the merged votes call good
    phantom_version: str
    stopped: bool = False


def _check(subjects, seconds, annotators) -> None:
    if isinstance(subjects, bool) or not isinstance(subjects, int) or not 1 <= subjects <= MAX_SUBJECTS:
        raise ConfigError(f"--subjects must be an integer in 1..{MAX_SUBJECTS}, got {subjects!r}")
    if not (isinstance(seconds, (int, float)) and 0 < seconds <= 3600):
        raise ConfigError(f"--seconds must be in (0, 3600], got {seconds!r}")
    if isinstance(annotators, bool) or not isinstance(annotators, int) or annotators < 1:
        raise ConfigError(f"--annotators must be an integer >= 1, got {annotators!r}")


def simulate_study(root, subjects: int = 24, seconds: float = 60.0, annotators: int = 3, seed: int = 0,
                   size: tuple[int, int] = (320, 240), video_fps: float = 30.0, stop=None):
    """Write the study into folder ``root`` (new or empty). A job: yields Progress, returns StudyResult."""
    import numpy as np

    from usdemo.annotate import LabelStore, RecordingRef, VoteRule, merge_and_save
    from usdemo.recording import Recording
    from usdemo.sim.annotators import simulate_annotators
    from usdemo.sim.record import SimulateConfig, simulate_recording
    from usdemo.sim.subject import make_subject
    from usdemo.sim.version import phantom_version
    from usdemo.study import Study

    _check(subjects, seconds, annotators)
    root = Path(root)
    if root.exists() and not root.is_dir():
        raise ConfigError(f"{root}: is a file; give a folder for the study")
    if root.is_dir() and any(p.name != "study.json" for p in root.iterdir()):
        raise ConfigError(f"{root}: is not empty; simulate-study writes a new study, give another folder")
    study = Study.open(root)
    paths: list[Path] = []
    good: dict[str, float] = {}
    names: list[str] = []
    for k in range(1, subjects + 1):
        subject = make_subject(k, seed)
        path = study.recordings_dir / f"{subject.pseudonym}.h5"
        cfg = SimulateConfig(subject=k, seconds=float(seconds), seed=seed * 1000 + k, size=tuple(size),
                             video_fps=float(video_fps), notes=f"simulated study, population seed {seed}")
        created = False
        try:
            for event in simulate_recording(path, cfg, stop=stop, subject=subject):
                created = True
                if not event.final:
                    yield Progress("step", stage=f"simulate {subject.pseudonym} ({k}/{subjects})",
                                   step=event.step, steps=event.steps)
        except BaseException:
            if created:
                path.unlink(missing_ok=True)
            raise
        if should_stop(stop):
            path.unlink(missing_ok=True)
            result = StudyResult(str(study.root), [str(p) for p in paths], names, good, {}, phantom_version(), True)
            yield Progress("stopped", message=f"stopped; {len(paths)} subject(s) simulated, not labelled", result=result)
            return result
        names = simulate_annotators(path, n=annotators, seed=seed * 1000 + k, study=study.root)
        with Recording.open(path) as rec:
            good[subject.pseudonym] = float(np.mean(np.asarray(rec.sim_truth()["video"]["label"])))
        paths.append(path)
    yield Progress("step", stage="merge labels", step=0, steps=1)
    items = [(RecordingRef.from_recording(p), LabelStore.for_recording(p, study.root)) for p in paths]
    saved = merge_and_save(items, "vote", VoteRule())
    merged = {}
    for p, s in zip(paths, saved):
        labels = np.asarray(s.result.labels)
        decided = labels[(labels == 0) | (labels == 1)]
        merged[p.stem] = float(decided.mean()) if len(decided) else float("nan")
    overall = float(np.mean(list(good.values())))
    result = StudyResult(str(study.root), [str(p) for p in paths], names, good, merged, phantom_version())
    yield Progress("done", message=f"wrote {len(paths)} recording(s), {len(names)} annotator(s) each, merged labels "
                   f"in {study.root}; {overall:.1%} of frames good", result=result)
    return result
