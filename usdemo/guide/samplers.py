"""Samplers of candidate (pose, wrench) pairs within the bound, behind one interface.

- ``paper``: Deng et al.'s Monte Carlo: N uniform draws (with replacement) from the
  demonstrated states D that lie within the bound of the current one, best Q wins.
- ``cem``: the cross-entropy method: a Gaussian over the probe-frame rotation vector
  and the 6-d wrench change, sampled, cut to its elites, refitted, a few rounds.
- ``gmm``: a Gaussian mixture (scikit-learn) fitted to the demonstrations, sampled and
  conditioned on the bound by rejection (uniform draws fill in where the mixture has
  too little mass inside the bound, counted in ``info['fallback']``).
- ``random``: one uniform draw within the bound, never scored for choosing (the baseline);
- ``uniform``: N uniform draws within the bound, best Q wins (the paper's rule without
  the demonstrations: what drawing from D adds).

Each returns :class:`Candidates`; the decision applies the accept rule.
"""

from __future__ import annotations

import abc
import dataclasses

import numpy as np
from scipy.spatial.transform import Rotation

from usdemo.errors import ConfigError
from usdemo.guide.feasible import FeasibleSet, FeasibleSetError
from usdemo.guide.geometry import Bound, ProbeState, compose, quat_of, uniform_ball
from usdemo.guide.scoring import Scorer

SAMPLERS = ("paper", "cem", "gmm", "random", "uniform")
NEEDS_FEASIBLE_SET = ("paper", "gmm")


@dataclasses.dataclass
class Candidates:
    """The candidates one sampler scored (K rows) and the index of its best."""

    quat_wxyz: np.ndarray  # (K, 4)
    wrench: np.ndarray  # (K, 6)
    q: np.ndarray  # (K,)
    best: int  # -1: no candidate
    info: dict = dataclasses.field(default_factory=dict)

    @classmethod
    def empty(cls, **info) -> Candidates:
        return cls(np.zeros((0, 4)), np.zeros((0, 6)), np.zeros(0), -1, info)


def uniform_in_bound(current: ProbeState, bound: Bound, n: int, rng: np.random.Generator):
    """n states uniform in the bound: a rotation vector in the ball of ``bound.deg``, a
    force change in the ball of ``bound.force_n``, a torque change in its ball."""
    rotvec = uniform_ball(rng, n, 3, bound.rad)
    dwrench = np.concatenate([uniform_ball(rng, n, 3, bound.force_n), uniform_ball(rng, n, 3, bound.torque_nm)], 1)
    return bound.project(current, rotvec, dwrench)


class Sampler(abc.ABC):
    name = ""
    uses_model = True  # False: proposes without looking at Q (the random baseline)

    @abc.abstractmethod
    def propose(self, current: ProbeState, scorer: Scorer, bound: Bound, n: int, rng: np.random.Generator) -> Candidates:
        """Score up to ``n`` candidates within ``bound`` of ``current``; return them."""

    @staticmethod
    def _scored(quats, wrenches, scorer: Scorer, **info) -> Candidates:
        if not len(quats):
            return Candidates.empty(**info)
        q = scorer.score(quats, wrenches)
        return Candidates(quats, wrenches, q, int(np.argmax(q)), info)


class PaperSampler(Sampler):
    """Uniform draws from the demonstrated states within the bound; the best of N."""

    name = "paper"

    def __init__(self, feasible: FeasibleSet):
        self.feasible = feasible

    def propose(self, current, scorer, bound, n, rng):
        inside = np.flatnonzero(bound.contains(current, self.feasible.pose, self.feasible.wrench))
        if not len(inside):
            return Candidates.empty(pool=0)
        pick = inside[rng.integers(0, len(inside), size=n)]
        return self._scored(self.feasible.pose[pick], self.feasible.wrench[pick], scorer, pool=int(len(inside)))


class RandomSampler(Sampler):
    """One uniform draw in the bound; its Q is computed only to report it."""

    name = "random"
    uses_model = False

    def propose(self, current, scorer, bound, n, rng):
        quats, wrenches = uniform_in_bound(current, bound, 1, rng)
        return self._scored(quats, wrenches, scorer)


class UniformSampler(Sampler):
    """N uniform draws in the bound, the best Q wins."""

    name = "uniform"

    def propose(self, current, scorer, bound, n, rng):
        quats, wrenches = uniform_in_bound(current, bound, n, rng)
        return self._scored(quats, wrenches, scorer)


class CemSampler(Sampler):
    """Cross-entropy method over (rotation vector, wrench change): ``iterations`` rounds of
    n / iterations samples each; the elites' mean and spread seed the next round."""

    name = "cem"

    def __init__(self, iterations: int = 4, elite_fraction: float = 0.1, smoothing: float = 0.8):
        if iterations < 1 or not 0.0 < elite_fraction <= 1.0:
            raise ConfigError("cem needs iterations >= 1 and an elite fraction in (0, 1]")
        self.iterations, self.elite_fraction, self.smoothing = int(iterations), float(elite_fraction), float(smoothing)

    def propose(self, current, scorer, bound, n, rng):
        rounds = max(1, min(self.iterations, n // 8))
        per_round = np.full(rounds, n // rounds)
        per_round[: n % rounds] += 1
        scale = np.array([bound.rad] * 3 + [bound.force_n] * 3 + [bound.torque_nm] * 3)
        mean, std = np.zeros(9), 0.5 * scale
        all_q, all_w, all_s = [], [], []
        for m in per_round:
            x = mean + std * rng.standard_normal((int(m), 9))
            rotvec, wrenches = bound.clip(current, x[:, :3], x[:, 3:])
            quats = compose(current.quat_wxyz, rotvec)
            q = scorer.score(quats, wrenches)
            all_q.append(quats), all_w.append(wrenches), all_s.append(q)
            # refit on the offsets actually used (after clipping into the bound)
            k = max(2, int(np.ceil(self.elite_fraction * m)))
            top = np.argsort(-q, kind="stable")[:k]
            elite = np.concatenate([rotvec[top], wrenches[top] - current.wrench[None, :]], 1)
            a = self.smoothing
            mean = a * elite.mean(0) + (1 - a) * mean
            std = np.maximum(a * elite.std(0) + (1 - a) * std, 0.02 * scale)
        quats, wrenches, q = np.concatenate(all_q), np.concatenate(all_w), np.concatenate(all_s)
        return Candidates(quats, wrenches, q, int(np.argmax(q)), {"rounds": int(rounds)})


class GmmSampler(Sampler):
    """A Gaussian mixture over the demonstrations (rotation vector about their mean
    orientation, wrench), standardized; sampled and kept where within the bound."""

    name = "gmm"

    def __init__(self, feasible: FeasibleSet, components: int = 8, seed: int = 0, oversample: int = 4, rounds: int = 6):
        from sklearn.mixture import GaussianMixture

        if len(feasible) < 10:
            raise FeasibleSetError(f"the feasible set holds {len(feasible)} samples: too few to fit a mixture (use paper or cem)")
        self.reference = Rotation.from_quat(feasible.pose, scalar_first=True).mean()
        x = self._features(feasible.pose, feasible.wrench)
        self.center, self.spread = x.mean(0), np.maximum(x.std(0), 1e-6)
        z = (x - self.center) / self.spread
        k = int(max(1, min(components, len(feasible) // 20)))
        self.mixture = GaussianMixture(k, covariance_type="full", reg_covar=1e-3, random_state=seed).fit(z)
        self._chol = np.linalg.cholesky(self.mixture.covariances_)
        self.oversample, self.rounds = int(oversample), int(rounds)

    def _features(self, pose, wrench):
        rv = (self.reference.inv() * Rotation.from_quat(pose, scalar_first=True)).as_rotvec()
        return np.concatenate([rv, np.asarray(wrench, dtype=np.float64)], 1)

    def sample_features(self, m: int, rng: np.random.Generator) -> np.ndarray:
        """m draws (rotation vector about the reference, wrench) from the mixture, with this
        generator (sklearn's own ``sample`` reseeds from its fixed random_state every call)."""
        comp = rng.choice(len(self.mixture.weights_), size=m, p=self.mixture.weights_)
        z = self.mixture.means_[comp] + np.einsum("mij,mj->mi", self._chol[comp], rng.standard_normal((m, 9)))
        return z * self.spread + self.center

    def sample(self, m: int, rng: np.random.Generator):
        """m draws as (quats (m, 4), wrenches (m, 6))."""
        x = self.sample_features(m, rng)
        return quat_of(self.reference * Rotation.from_rotvec(x[:, :3])), x[:, 3:]

    def propose(self, current, scorer, bound, n, rng):
        kept_q, kept_w, have = [], [], 0
        for _ in range(self.rounds):
            x = self.sample_features(self.oversample * n, rng)
            x = x[bound.wrench_ok(current, x[:, 3:])]  # cheap test first: orientations only for these
            quats = quat_of(self.reference * Rotation.from_rotvec(x[:, :3])) if len(x) else np.zeros((0, 4))
            inside = bound.angle_ok(current, quats) if len(x) else np.zeros(0, bool)
            kept_q.append(quats[inside]), kept_w.append(x[inside, 3:])
            have += int(inside.sum())
            if have >= n:
                break
        quats, wrenches = np.concatenate(kept_q)[:n], np.concatenate(kept_w)[:n]
        fallback = n - len(quats)
        if fallback:
            fq, fw = uniform_in_bound(current, bound, fallback, rng)
            quats, wrenches = np.concatenate([quats, fq]), np.concatenate([wrenches, fw])
        return self._scored(quats, wrenches, scorer, fallback=int(fallback))


def make_sampler(name: str, feasible: FeasibleSet | None = None, seed: int = 0) -> Sampler:
    """A sampler by name; ``paper`` and ``gmm`` need the run's feasible set."""
    if name not in SAMPLERS:
        raise ConfigError(f"unknown sampler {name!r}: choose one of {', '.join(SAMPLERS)}")
    if name in NEEDS_FEASIBLE_SET and feasible is None:
        raise FeasibleSetError(f"the {name} sampler draws from the demonstrations: it needs the run's feasible sets")
    if name == "paper":
        return PaperSampler(feasible)
    if name == "gmm":
        return GmmSampler(feasible, seed=seed)
    if name == "cem":
        return CemSampler()
    if name == "uniform":
        return UniformSampler()
    return RandomSampler()


__all__ = ["SAMPLERS", "Candidates", "CemSampler", "GmmSampler", "PaperSampler", "RandomSampler", "Sampler", "UniformSampler",
           "make_sampler", "uniform_in_bound"]
