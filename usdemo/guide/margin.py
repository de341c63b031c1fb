"""The margin of a move: is the model's gain larger than what it cannot tell apart?

The best of N candidates always scores a little above the current state, even for a model
whose Q barely depends on the pose and force: picking the largest of 1000 near-equal
numbers is itself a gain. So a move is proposed only when the model's own spread says the
gain is real. The spread comes from Monte Carlo dropout on the head (Gal & Ghahramani,
2016): the image embedding is computed once in eval mode, as for scoring; then the head
runs ``passes`` times with its dropout layers drawing masks, the best candidate and the
current state under the *same* mask in each pass, so each pass gives one paired gain
``q_best - q_now`` (a candidate's gain over itself is exactly 0 in every pass, whatever
the mask). Of those gains:

- ``gain_low``, their ``1 - confidence`` quantile: the move is a gain in at least
  ``confidence`` of the model's dropout samples only when it is > 0. A quantile and not a
  confidence bound of the mean: the bound of the mean shrinks as 1/sqrt(passes), so with
  enough passes any gain, however small next to the model's spread, would pass;
- ``gain_mean``, their mean, which must be at least ``min_gain``: a gain the model is sure
  of but that is too small to be worth moving the probe for is no reason to move it.

The masks come from a generator seeded by ``seed`` at every decision, so one decision's
margin depends on its own image and state only (not on what was decided before). A
scorer without dropout (the phantom's q* of the oracle, a model trained without dropout)
has no spread: there the best candidate is proposed when its Q beats the current Q, as
before; the ``random`` baseline always moves.
"""

from __future__ import annotations

import dataclasses

import numpy as np

from usdemo.errors import ConfigError

DEFAULT_PASSES = 32
DEFAULT_CONFIDENCE = 0.9
DEFAULT_MIN_GAIN = 0.01
STAY = "stay: no better pose within reach"
"""What every front end says when the proposal is to stay (CLI, JSON, Guide view, OpenIGTLink)."""


@dataclasses.dataclass(frozen=True)
class Margin:
    """How sure the model is of one decision's gain (module docstring)."""

    passes: int
    gain_mean: float
    gain_low: float  # the (1 - confidence) quantile of the paired gains
    gain_std: float
    p_gain: float  # the fraction of passes in which the best candidate beats the current state
    confidence: float
    min_gain: float

    @property
    def move(self) -> bool:
        return self.gain_low > 0.0 and self.gain_mean >= self.min_gain

    def why(self) -> str:
        """One line: the gain, its bound, the passes, and which test decided."""
        pct = f"{100 * (1 - self.confidence):g} %"
        figures = (f"gain {_signed(self.gain_mean)}, {pct} quantile {_signed(self.gain_low)} "
                   f"over {self.passes} dropout passes")
        if self.move:
            return figures
        if self.gain_low <= 0.0:
            return f"{figures}: within the model's spread"
        return f"{figures}: below the minimum gain {self.min_gain:g}"

    def to_dict(self) -> dict:
        return {"passes": int(self.passes), "gain_mean": round(float(self.gain_mean), 6),
                "gain_low": round(float(self.gain_low), 6), "gain_std": round(float(self.gain_std), 6),
                "p_gain": round(float(self.p_gain), 4), "confidence": float(self.confidence),
                "min_gain": float(self.min_gain), "move": bool(self.move)}


@dataclasses.dataclass(frozen=True)
class MarginRule:
    """The parameters of the margin: ``passes`` dropout passes, the ``confidence`` that the
    gain is > 0, the ``min_gain`` in Q, the ``seed`` of the masks."""

    passes: int = DEFAULT_PASSES
    confidence: float = DEFAULT_CONFIDENCE
    min_gain: float = DEFAULT_MIN_GAIN
    seed: int = 0

    def __post_init__(self):
        if int(self.passes) < 2:
            raise ConfigError(f"the margin needs at least 2 dropout passes, got {self.passes}")
        if not 0.5 <= float(self.confidence) < 1.0:
            raise ConfigError(f"the margin's confidence must be in [0.5, 1), got {self.confidence}")
        if not float(self.min_gain) >= 0.0:
            raise ConfigError(f"the minimum gain must be >= 0 (a difference of Q), got {self.min_gain}")

    def judge(self, scorer, current, best_quat, best_wrench) -> Margin | None:
        """The margin of moving from ``current`` (a ProbeState) to the best candidate, or None
        when the scorer has no dropout to give a spread (then the plain rule applies)."""
        quats = np.stack([np.asarray(best_quat, np.float64), current.quat_wxyz])
        wrenches = np.stack([np.asarray(best_wrench, np.float64), current.wrench])
        q = scorer.dropout_q(quats, wrenches, int(self.passes), int(self.seed))
        if q is None:
            return None
        return margin_of(q[:, 0] - q[:, 1], self.confidence, self.min_gain)


def _signed(x: float) -> str:
    """A gain in Q: four decimals, or two significant digits below 0.001 (a tiny gain is not 0)."""
    return f"{x:+.4f}" if x == 0.0 or abs(x) >= 1e-3 else f"{x:+.1e}"


def margin_of(gains: np.ndarray, confidence: float = DEFAULT_CONFIDENCE, min_gain: float = DEFAULT_MIN_GAIN) -> Margin:
    """The margin of T paired gains (one per dropout pass)."""
    g = np.asarray(gains, dtype=np.float64)
    return Margin(passes=int(len(g)), gain_mean=float(g.mean()), gain_low=float(np.quantile(g, 1.0 - confidence)),
                  gain_std=float(g.std(ddof=1)) if len(g) > 1 else 0.0, p_gain=float(np.mean(g > 0.0)),
                  confidence=float(confidence), min_gain=float(min_gain))
