"""Guidance as jobs (usdemo/jobs.py): a proposal for chosen frames of a recording.

``guide_recording`` yields one ``step`` record per frame, carrying that frame's
:class:`Decision` as its ``result``, and returns a :class:`GuideRun`; the CLI drives it with ``run_in_terminal``, the GUI with its worker.
The closed-loop evaluation (``usdemo.guide.closed_loop``) and the live loop
(``usdemo.guide.live``) are jobs of the same shape.
"""

from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np

from usdemo.errors import ConfigError
from usdemo.guide.decision import Decision, Guide
from usdemo.jobs import Progress, should_stop


def parse_frames(spec: str | None, n_frames: int) -> np.ndarray:
    """``A:B:STEP`` (Python slice rules, each part optional; a single ``A`` is one frame)."""
    if n_frames <= 0:
        raise ConfigError("the recording has no video frames to guide on")
    if spec is None or spec == "":
        return np.arange(0, n_frames, max(1, n_frames // 20))
    parts = spec.split(":")
    try:
        values = [int(p) if p.strip() else None for p in parts]
    except ValueError:
        raise ConfigError(f"--frames {spec!r}: expected A:B:STEP with whole numbers, e.g. 0:300:30") from None
    if len(values) == 1:
        a = values[0]
        if a is None or not -n_frames <= a < n_frames:
            raise ConfigError(f"--frames {spec}: the recording has frames 0..{n_frames - 1}")
        return np.array([a % n_frames])
    if len(values) > 3 or (len(values) == 3 and values[2] is not None and values[2] <= 0):
        raise ConfigError(f"--frames {spec!r}: expected A:B:STEP with a positive STEP")
    chosen = np.arange(n_frames)[slice(*values)]
    if not len(chosen):
        raise ConfigError(f"--frames {spec} selects no frame of the recording's 0..{n_frames - 1}")
    return chosen


@dataclasses.dataclass
class GuideRun:
    recording: str
    decisions: list[Decision]
    skipped: list[int]  # frames without a valid pose or force

    def to_dict(self, with_candidates: bool = False) -> dict:
        seconds = [d.seconds for d in self.decisions]
        return {"recording": self.recording, "sampler": self.decisions[0].sampler if self.decisions else None,
                "decisions": [d.to_dict(with_candidates) for d in self.decisions],
                "skipped_frames": [int(i) for i in self.skipped],
                "median_seconds": float(np.median(seconds)) if seconds else None}


def guide_recording(guide: Guide, path: str | Path, frames: str | None = None, stop=None):
    """A proposal for each chosen frame of a recording (pose and force at the frame's time)."""
    from usdemo.recording import Recording

    path = Path(path)
    if not path.is_file():
        raise ConfigError(f"recording {path} does not exist")
    yield Progress("prepare", message=f"reading {path.name}")
    decisions, skipped = [], []
    with Recording.open(path) as rec:
        chosen = parse_frames(frames, rec.n_frames)
        samples = rec.frame_samples()
        for k, i in enumerate(chosen):
            if should_stop(stop):
                result = GuideRun(str(path), decisions, skipped)
                yield Progress("stopped", step=k, steps=len(chosen), result=result,
                               message=f"stopped after {k} of {len(chosen)} frames")
                return result
            if not samples.valid[i]:
                skipped.append(int(i))
                continue
            # A generator of its own per frame, seeded by the guide's seed: frame i gets the same
            # proposal whatever other frames are asked for with it (and the same as the Guide view's).
            d = guide.decide(rec.frame(int(i)), samples.quat[i], samples.wrench[i], frame=int(i),
                             rng=np.random.default_rng(guide.seed))
            decisions.append(d)
            yield Progress("step", stage="guide", step=k + 1, steps=len(chosen),
                           metrics={"frame": int(i), "q": d.current.q, "q_proposed": d.proposed.q},
                           message=f"frame {i}: Q {d.current.q:.2f} -> {d.proposed.q:.2f}", result=d)
    result = GuideRun(str(path), decisions, skipped)
    note = f", {len(skipped)} without pose or force skipped" if skipped else ""
    yield Progress("done", result=result, message=f"{len(decisions)} proposals on {path.name}{note}")
    return result
