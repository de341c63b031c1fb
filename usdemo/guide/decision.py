"""One guidance decision: from (S_t, P_t, F_t), the next (P', F') and what the model expects of it.

:class:`Guide` embeds the image once, lets its sampler score candidates within the
bound, and applies the accept rule: the best candidate is proposed when its Q beats
the current Q; otherwise the proposal is to stay (the paper keeps the best of N; usdemo
also says whether that best is any better than where the probe is). The ``random``
baseline always moves.

A decision's JSON (``Decision.to_dict``)::

    {"sampler": "cem", "frame": 120,
     "current":  {"quat_wxyz": [w, x, y, z], "wrench": [Fx, Fy, Fz, Tx, Ty, Tz], "q": 0.21},
     "proposed": {"quat_wxyz": [...], "wrench": [...], "q": 0.83},
     "accepted": true, "evaluations": 1001, "n_candidates": 1000,
     "seconds": 0.004, "embed_s": 0.003, "info": {...},
     "candidates": {"quat_wxyz": [[...]], "wrench": [[...]], "q": [...]}}   # only when asked
"""

from __future__ import annotations

import dataclasses
import time
from pathlib import Path

import numpy as np

from usdemo.guide.geometry import Bound, ProbeState
from usdemo.guide.samplers import Candidates, Sampler, make_sampler
from usdemo.guide.scoring import ModelScorer, Scorer


@dataclasses.dataclass(frozen=True)
class ScoredState:
    """A probe state and its quality Q (the model's, or q* for an oracle)."""

    quat_wxyz: np.ndarray
    wrench: np.ndarray
    q: float

    @property
    def state(self) -> ProbeState:
        return ProbeState.of(self.quat_wxyz, self.wrench)

    def to_dict(self) -> dict:
        return {"quat_wxyz": [round(float(v), 7) for v in self.quat_wxyz],
                "wrench": [round(float(v), 6) for v in self.wrench], "q": round(float(self.q), 6)}


@dataclasses.dataclass
class Decision:
    sampler: str
    current: ScoredState
    proposed: ScoredState
    accepted: bool  # the proposal is a move (False: stay where the probe is)
    candidates: Candidates
    evaluations: int  # (P, F) pairs scored for this decision, the current one included
    seconds: float  # the whole decision, embedding included
    embed_s: float
    frame: int | None = None

    def to_dict(self, with_candidates: bool = False) -> dict:
        d = {"sampler": self.sampler}
        if self.frame is not None:
            d["frame"] = int(self.frame)
        d.update(current=self.current.to_dict(), proposed=self.proposed.to_dict(), accepted=bool(self.accepted),
                 evaluations=int(self.evaluations), n_candidates=int(len(self.candidates.q)),
                 seconds=round(self.seconds, 6), embed_s=round(self.embed_s, 6), info=dict(self.candidates.info))
        if with_candidates:
            c = self.candidates
            d["candidates"] = {"quat_wxyz": np.round(c.quat_wxyz, 7).tolist(), "wrench": np.round(c.wrench, 6).tolist(),
                               "q": np.round(c.q, 6).tolist()}
        return d


class Guide:
    """A scorer, a sampler, a bound and a budget: ``decide`` turns a measured state into a proposal."""

    def __init__(self, scorer: Scorer, sampler: Sampler, bound: Bound | None = None, n: int = 1000, seed: int = 0):
        if int(n) < 1:
            from usdemo.errors import ConfigError

            raise ConfigError(f"the number of candidates must be >= 1, got {n}")
        self.scorer, self.sampler = scorer, sampler
        self.bound = bound or Bound()
        self.n = int(n)
        self.seed = int(seed)
        self.rng = np.random.default_rng(seed)

    def decide(self, image: np.ndarray | None, quat_wxyz, wrench, *, context=None, frame: int | None = None,
               rng: np.random.Generator | None = None) -> Decision:
        """Propose the next (pose, wrench) from the current image and measured state."""
        rng = self.rng if rng is None else rng
        t0 = time.perf_counter()
        current = ProbeState.of(quat_wxyz, wrench)
        used0 = self.scorer.evaluations
        self.scorer.begin(image, context)
        self.scorer.set_state(current)
        q_now = float(self.scorer.score(current.quat_wxyz[None], current.wrench[None])[0])
        cands = self.sampler.propose(current, self.scorer, self.bound, self.n, rng)
        here = ScoredState(current.quat_wxyz, current.wrench, q_now)
        move = cands.best >= 0 and (not self.sampler.uses_model or cands.q[cands.best] > q_now)
        proposed = (ScoredState(cands.quat_wxyz[cands.best], cands.wrench[cands.best], float(cands.q[cands.best]))
                    if move else here)
        return Decision(self.sampler.name, here, proposed, bool(move), cands, self.scorer.evaluations - used0,
                        time.perf_counter() - t0, self.scorer.embed_s, frame)


def load_guide(checkpoint: str | Path, sampler: str = "cem", n: int = 1000, bound: Bound | None = None,
               seed: int = 0) -> Guide:
    """A Guide over a trained model (``RUN/best.pt``); ``paper`` and ``gmm`` read the run's feasible sets."""
    from usdemo.guide.feasible import load_for_run
    from usdemo.model.checkpoint import load_model

    from usdemo.guide.scoring import check_model_for_guidance

    model, ckpt = load_model(checkpoint)
    check_model_for_guidance(ckpt, checkpoint)
    feasible = load_for_run(checkpoint) if sampler in ("paper", "gmm") else None
    scorer = ModelScorer(model, image_size=ckpt["architecture"].get("image_size"))
    return Guide(scorer, make_sampler(sampler, feasible, seed), bound, n, seed)
