"""One guidance decision: from (S_t, P_t, F_t), the next (P', F') and what the model expects of it.

:class:`Guide` embeds the image once, lets its sampler score candidates within the
bound, and applies the accept rule. The paper keeps the best of N; usdemo moves the probe
only when that best is a real gain over where the probe is:

- a model with dropout: the margin of usdemo/guide/margin.py, the gain of the best
  candidate over the current state in the model's own dropout samples (its low quantile
  above 0 and its mean at least a small minimum);
- a scorer without dropout (the oracle's q*): the best candidate's Q beats the current Q;
- the ``random`` baseline always moves.

Otherwise the proposal is to stay, in words "stay: no better pose within reach"
(usdemo/guide/advice.py says a move in words). ``why`` says which test decided.

A decision's JSON (``Decision.to_dict``)::

    {"sampler": "cem", "frame": 120,
     "current":  {"quat_wxyz": [w, x, y, z], "wrench": [Fx, Fy, Fz, Tx, Ty, Tz], "q": 0.21},
     "proposed": {"quat_wxyz": [...], "wrench": [...], "q": 0.83},
     "accepted": true, "advice": "tilt 6.2 deg toward +x (pitch +6.1, roll -1.0), twist 3.1 deg clockwise, Fz 5.1 -> 7.9 N",
     "why": "gain +0.6100, 10 % quantile +0.4800 over 32 dropout passes",
     "q_best": 0.83, "margin": {"passes": 32, "gain_mean": 0.61, "gain_low": 0.48, "gain_std": 0.09,
                                 "p_gain": 1.0, "confidence": 0.9, "min_gain": 0.01, "move": true},
     "turn": {"tilt_deg": 6.2, "toward": "+x", "pitch_deg": 6.1, "roll_deg": -1.0, "twist_deg": 3.1, "total_deg": 6.9},
     "evaluations": 1001, "n_candidates": 1000,
     "seconds": 0.004, "embed_s": 0.003, "info": {...},
     "candidates": {"quat_wxyz": [[...]], "wrench": [[...]], "q": [...]}}   # only when asked

``margin`` is null where the scorer has no dropout; ``turn`` is the move of ``proposed``
(all zero when staying); ``q_best`` the best candidate's Q whether or not it is proposed.
"""

from __future__ import annotations

import dataclasses
import time
from pathlib import Path

import numpy as np

from usdemo.guide.geometry import Bound, ProbeState
from usdemo.guide.margin import Margin, MarginRule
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
    margin: Margin | None = None  # the model's spread of the gain (None: the scorer has none)
    why: str = ""  # which test decided, in one line

    @property
    def q_best(self) -> float:
        """The best candidate's Q, proposed or not (NaN without candidates)."""
        c = self.candidates
        return float(c.q[c.best]) if c.best >= 0 else float("nan")

    @property
    def advice(self) -> str:
        """The proposal in words (usdemo.guide.advice)."""
        from usdemo.guide.advice import advice

        return advice(self)

    def turn(self):
        """The proposed move as tilt and twist (usdemo.guide.advice.Turn)."""
        from usdemo.guide.advice import turn_between

        return turn_between(self.current.quat_wxyz, self.proposed.quat_wxyz)

    def to_dict(self, with_candidates: bool = False) -> dict:
        d = {"sampler": self.sampler}
        if self.frame is not None:
            d["frame"] = int(self.frame)
        q_best = self.q_best
        d.update(current=self.current.to_dict(), proposed=self.proposed.to_dict(), accepted=bool(self.accepted),
                 advice=self.advice, why=self.why, q_best=None if np.isnan(q_best) else round(q_best, 6),
                 margin=None if self.margin is None else self.margin.to_dict(), turn=self.turn().to_dict(),
                 evaluations=int(self.evaluations), n_candidates=int(len(self.candidates.q)),
                 seconds=round(self.seconds, 6), embed_s=round(self.embed_s, 6), info=dict(self.candidates.info))
        if with_candidates:
            c = self.candidates
            d["candidates"] = {"quat_wxyz": np.round(c.quat_wxyz, 7).tolist(), "wrench": np.round(c.wrench, 6).tolist(),
                               "q": np.round(c.q, 6).tolist()}
        return d


class Guide:
    """A scorer, a sampler, a bound and a budget: ``decide`` turns a measured state into a proposal.

    ``margin``: the parameters of the accept rule's margin (default :class:`MarginRule`
    with the masks seeded by ``seed``)."""

    def __init__(self, scorer: Scorer, sampler: Sampler, bound: Bound | None = None, n: int = 1000, seed: int = 0,
                 margin: MarginRule | None = None):
        if int(n) < 1:
            from usdemo.errors import ConfigError

            raise ConfigError(f"the number of candidates must be >= 1, got {n}")
        self.scorer, self.sampler = scorer, sampler
        self.bound = bound or Bound()
        self.n = int(n)
        self.seed = int(seed)
        self.rng = np.random.default_rng(seed)
        self.margin = margin if margin is not None else MarginRule(seed=self.seed)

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
        move, margin, why = self._accept(current, cands, q_now)
        proposed = (ScoredState(cands.quat_wxyz[cands.best], cands.wrench[cands.best], float(cands.q[cands.best]))
                    if move else here)
        return Decision(self.sampler.name, here, proposed, bool(move), cands, self.scorer.evaluations - used0,
                        time.perf_counter() - t0, self.scorer.embed_s, frame, margin, why)

    def _accept(self, current: ProbeState, cands: Candidates, q_now: float) -> tuple[bool, Margin | None, str]:
        """The accept rule (module docstring): (move?, the margin or None, why)."""
        if cands.best < 0:
            return False, None, "no candidate within the bound"
        if not self.sampler.uses_model:
            return True, None, "a random move: the baseline takes no accept rule"
        q_best = float(cands.q[cands.best])
        margin = self.margin.judge(self.scorer, current, cands.quat_wxyz[cands.best], cands.wrench[cands.best])
        if margin is not None:
            return margin.move, margin, margin.why()
        move = q_best > q_now
        return move, None, f"best Q {q_best:.4f} {'beats' if move else 'does not beat'} the current {q_now:.4f}"


def load_guide(checkpoint: str | Path, sampler: str = "cem", n: int = 1000, bound: Bound | None = None,
               seed: int = 0, margin: MarginRule | None = None) -> Guide:
    """A Guide over a trained model (``RUN/best.pt``); ``paper`` and ``gmm`` read the run's feasible sets."""
    from usdemo.guide.feasible import load_for_run
    from usdemo.model.checkpoint import load_model

    from usdemo.guide.scoring import check_model_for_guidance

    model, ckpt = load_model(checkpoint)
    check_model_for_guidance(ckpt, checkpoint)
    feasible = load_for_run(checkpoint) if sampler in ("paper", "gmm") else None
    scorer = ModelScorer(model, image_size=ckpt["architecture"].get("image_size"))
    return Guide(scorer, make_sampler(sampler, feasible, seed), bound, n, seed, margin)
