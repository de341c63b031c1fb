"""Guidance frame by frame, for a view that steps through a recording or follows a running acquisition (no Qt).

:class:`RecordingGuide` makes the decision for any one frame of a recording with a fresh
generator seeded by ``seed``, so frame i shows exactly what ``usdemo guide CKPT REC
--frames i --seed SEED`` prints, in whatever order frames are visited.
:func:`decision_view` turns a decision into the numbers a view draws (the angles of
usdemo.quaternion, the turn in degrees split into tilt and twist about the beam, the
proposal in words, the margin, the wrench Fz first, the candidate cloud as orientation
offsets). The live loop on an acquisition that is already running (the
Acquire tab's) is :func:`usdemo.guide.live.guide_acquisition`, the one the command line
runs; the window runs it with the decisions made in a process of their own
(:func:`usdemo.guide.decider.guide_in_process`).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from usdemo.errors import ConfigError
from usdemo.guide.decision import Decision, Guide, load_guide
from usdemo.guide.geometry import Bound, ProbeState, geodesic_deg, offset_rotvec
from usdemo.jobs import Progress, should_stop
from usdemo.quaternion import pose_angles

FORCE_ORDER = (2, 0, 1, 3, 4, 5)  # Fz first: the contact force is what a sonographer controls most
FORCE_NAMES = ("Fz", "Fx", "Fy", "Tx", "Ty", "Tz")


class RecordingGuide:
    """A guide over one recording: decisions per frame, Q along the recording, its labels."""

    def __init__(self, guide: Guide, recording: str | Path, seed: int = 0, study: str | Path | None = None):
        from usdemo.recording import Recording

        self.guide, self.seed, self.path = guide, int(seed), Path(recording)
        if not self.path.is_file():
            raise ConfigError(f"recording {self.path} does not exist")
        self.rec = Recording.open(self.path)
        self.samples = self.rec.frame_samples()
        self.n_frames = int(self.rec.n_frames)
        self.labels, self.label_source = self._labels(study)

    @classmethod
    def load(cls, checkpoint, recording, sampler: str = "cem", n: int = 1000, seed: int = 0,
             bound: Bound | None = None, study=None) -> RecordingGuide:
        return cls(load_guide(checkpoint, sampler, n, bound, seed), recording, seed, study)

    def _labels(self, study):
        from usdemo.errors import UsdemoError
        from usdemo.model.data import frame_labels

        try:
            values, source = frame_labels(self.rec, self.path, "auto", Path(study) if study else None)
        except UsdemoError:
            return None, "none"
        return np.asarray(values)[: self.n_frames], source

    def valid(self, frame: int) -> bool:
        return bool(self.samples.valid[int(frame)])

    def decide(self, frame: int) -> Decision | None:
        """The decision for ``frame`` (None where the frame has no valid pose or force)."""
        i = int(frame)
        if not 0 <= i < self.n_frames:
            raise ConfigError(f"frame {i} is outside the recording's 0..{self.n_frames - 1}")
        if not self.valid(i):
            return None
        return self.guide.decide(self.rec.frame(i), self.samples.quat[i], self.samples.wrench[i], frame=i,
                                 rng=np.random.default_rng(self.seed))

    def q_along(self, step: int = 1, stop=None):
        """A job: the model's Q of the measured state at every ``step``-th frame; returns (frames, q)."""
        frames = np.arange(0, self.n_frames, max(1, int(step)))
        q = np.full(len(frames), np.nan)
        scorer = self.guide.scorer
        for k, i in enumerate(frames):
            if should_stop(stop):
                break
            if self.valid(i):
                scorer.begin(self.rec.frame(int(i)))
                scorer.set_state(ProbeState.of(self.samples.quat[i], self.samples.wrench[i]))
                q[k] = float(scorer.score(np.asarray(self.samples.quat[i])[None], np.asarray(self.samples.wrench[i])[None])[0])
            if k % 10 == 9 or k == len(frames) - 1:
                yield Progress("step", stage="Q along the recording", step=k + 1, steps=len(frames))
        result = (frames, q)
        yield Progress("done", result=result, message=f"Q at {int(np.isfinite(q).sum())} frames")
        return result

    def close(self) -> None:
        self.rec.close()


def decision_view(d: Decision) -> dict:
    """What a view shows of one decision, every number from the decision itself."""
    cur, prop = d.current, d.proposed
    angles = pose_angles(np.stack([cur.quat_wxyz, prop.quat_wxyz]))
    c = d.candidates
    offsets = np.degrees(offset_rotvec(cur.quat_wxyz, c.quat_wxyz)) if len(c.q) else np.zeros((0, 3))
    order = list(FORCE_ORDER)
    return {
        "frame": d.frame, "sampler": d.sampler, "n": int(len(c.q)), "evaluations": int(d.evaluations),
        "ms": 1e3 * d.seconds, "q_current": float(cur.q), "q_proposed": float(prop.q), "accepted": bool(d.accepted),
        "advice": d.advice, "why": d.why, "q_best": d.q_best,
        "margin": None if d.margin is None else d.margin.to_dict(),
        "angles_current": angles[0], "angles_proposed": angles[1],
        "turn_deg": float(geodesic_deg(cur.quat_wxyz, prop.quat_wxyz)), "turn": d.turn(),
        "force_names": FORCE_NAMES, "force_current": np.asarray(cur.wrench)[order],
        "force_proposed": np.asarray(prop.wrench)[order],
        "offsets_deg": offsets, "candidate_q": np.asarray(c.q), "best": int(c.best),
        "cloud": cloud_raster(offsets, np.asarray(c.q)),
    }


CLOUD_CELLS = 48  # the candidate cloud's raster, cells a side


def cloud_raster(offsets_deg: np.ndarray, q: np.ndarray, cells: int = CLOUD_CELLS) -> dict:
    """The candidate cloud as one small image a view draws at once (not a point per candidate).

    Offsets (degrees about the probe's x and y) fall into ``cells`` x ``cells`` cells over
    a square of half-width ``extent`` degrees; each cell holds the best Q of its candidates,
    scaled over this cloud's own Q range to 1..255 (0: no candidate), as ``index`` (uint8,
    rows along y). ``low`` and ``high`` are that range.
    """
    index = np.zeros((cells, cells), np.uint8)
    if not len(q):
        return {"index": index, "extent": 1.0, "low": float("nan"), "high": float("nan")}
    xy = np.asarray(offsets_deg, float)[:, :2]
    extent = max(1.0, float(np.ceil(np.max(np.abs(xy)))))
    ij = np.clip(((xy + extent) / (2 * extent) * cells).astype(int), 0, cells - 1)
    low, high = float(np.min(q)), float(np.max(q))
    scaled = (np.asarray(q, float) - low) / (high - low) if high > low else np.full(len(q), 0.5)
    level = (1 + np.round(scaled * 254)).astype(np.uint8)
    np.maximum.at(index, (ij[:, 1], ij[:, 0]), level)
    return {"index": index, "extent": extent, "low": low, "high": high}

