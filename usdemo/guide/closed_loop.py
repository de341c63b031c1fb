"""Closed-loop evaluation on the phantom: does following the proposals give a good image?

From bad starts on held-out subjects (usdemo.guide.phantom_env), each method proposes,
the simulated hand executes with noise, the phantom re-renders, and q* judges the new
state. Methods, on the same starts and execution-noise seeds:

- each requested sampler scoring with the model's Q (``cem``, ``paper``, ``cem:200`` ...);
- ``oracle``: the same sampler scoring with q* itself (knowing even the unreported slide);
- ``random``: a uniform move within the bound; ``stay``: hold the probe.

A start counts as *unreachable* when no oracle reaches q* >= 0.5 from it: neither a
best-of-``reach_n`` uniform search scored by q* without execution noise over
``reach_factor`` times the steps, nor any oracle method. Success rates are over the
reachable starts (``success_rate``) and over all (``success_rate_all``).
"""

from __future__ import annotations

import dataclasses
import math
import time
import warnings

import numpy as np
from scipy import stats

from usdemo.errors import ConfigError
from usdemo.guide.decision import Guide
from usdemo.guide.geometry import Bound
from usdemo.guide.phantom_env import EXECUTION_NOISE, START_DISTRIBUTION, START_KINDS, PhantomEnv
from usdemo.guide.samplers import SAMPLERS, make_sampler
from usdemo.guide.scoring import FunctionScorer, ModelScorer, check_model_for_guidance
from usdemo.jobs import Progress, should_stop


def parse_sampler_spec(spec: str, n_default: int) -> tuple[str, int]:
    """``NAME`` or ``NAME:N`` -> (name, N)."""
    name, _, n = spec.partition(":")
    if name not in SAMPLERS:
        raise ConfigError(f"unknown sampler {name!r}: choose among {', '.join(SAMPLERS)} (NAME or NAME:N)")
    try:
        value = int(n) if n else int(n_default)
    except ValueError:
        raise ConfigError(f"--sampler {spec!r}: N must be a whole number, as in cem:200") from None
    if value < 1:
        raise ConfigError(f"--sampler {spec!r}: N must be >= 1")
    return name, value


@dataclasses.dataclass
class EvalConfig:
    checkpoint: str
    subjects: tuple[int, ...]
    starts: int = 100
    steps: int = 10
    samplers: tuple[str, ...] = ("cem",)
    n: int = 1000
    bound: Bound = dataclasses.field(default_factory=Bound)
    seed: int = 0
    frame_size: tuple[int, int] = (240, 320)  # (H, W): the simulated recordings' default
    reach_n: int = 2000
    reach_factor: int = 3
    demo_seconds: float = 120.0


@dataclasses.dataclass
class _Method:
    label: str
    sampler: str
    n: int
    scorer: str  # "model", "oracle" or "none"
    guide: Guide | None = None


def _held_out_check(ckpt: dict, feasible, envs: dict) -> None:
    split = ckpt.get("split") or {}
    seen = set(split.get("train_subjects") or []) | set(split.get("val_subjects") or [])
    if feasible is not None:
        seen |= set(feasible.subjects)
    used = sorted(set(e.pseudonym for e in envs.values()) & seen)
    if used:
        raise ConfigError(f"{', '.join(used)} took part in training this model (training or checkpoint choice): "
                          f"guide-eval uses held-out subjects only; its subjects were {', '.join(sorted(seen))}")


def _methods(cfg: EvalConfig, model, ckpt, feasible) -> list[_Method]:
    specs = [parse_sampler_spec(s, cfg.n) for s in cfg.samplers]
    labels = list(cfg.samplers)
    methods = []
    for (name, n), label in zip(specs, labels):
        scorer = ModelScorer(model, image_size=ckpt["architecture"].get("image_size"))
        methods.append(_Method(label, name, n, "model" if name != "random" else "none",
                               Guide(scorer, make_sampler(name, feasible, cfg.seed), cfg.bound, n, cfg.seed)))
    for (name, n), label in zip(specs, labels):
        if name == "random":
            continue
        oracle = FunctionScorer(lambda q, w, ctx: ctx[0].quality(q, w, ctx[1].offset_mm), "q*")
        methods.append(_Method("oracle" if len(specs) == 1 else f"oracle-{label}", name, n, "oracle",
                               Guide(oracle, make_sampler(name, feasible, cfg.seed), cfg.bound, n, cfg.seed)))
    if not any(m.sampler == "random" for m in methods):
        scorer = ModelScorer(model, image_size=ckpt["architecture"].get("image_size"))
        methods.append(_Method("random", "random", 1, "none", Guide(scorer, make_sampler("random"), cfg.bound, 1, cfg.seed)))
    methods.append(_Method("stay", "stay", 0, "none"))
    return methods


def _spearman(q: np.ndarray, truth: np.ndarray) -> float:
    if len(q) < 3 or np.ptp(q) == 0 or np.ptp(truth) == 0:
        return math.nan
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        return float(stats.spearmanr(q, truth).statistic)


def _run_one(method: _Method, env: PhantomEnv, start, steps: int, seed_key, exec_noise: bool = True) -> dict:
    exec_rng = np.random.default_rng([*seed_key, 23])
    samp_rng = np.random.default_rng([*seed_key, 37, sum(map(ord, method.label))])
    state, trace = start, [env.q_star(start)]
    record = {"success": False, "steps": None, "evaluations": 0, "decisions": 0, "seconds": [], "spearman": []}
    for t in range(1, steps + 1):
        if method.guide is None:  # stay: hold the probe where it is
            target = (state.quat_wxyz, state.wrench)
        else:
            # the random move's Q is reported like any proposal's, so it sees the image too
            image = env.render(state) if isinstance(method.guide.scorer, ModelScorer) else None
            d = method.guide.decide(image, state.quat_wxyz, state.wrench, context=(env, state), rng=samp_rng)
            target = (d.proposed.quat_wxyz, d.proposed.wrench)
            record["evaluations"] += d.evaluations if method.scorer != "none" else 0
            record["decisions"] += 1
            record["seconds"].append(d.seconds)
            if method.scorer == "model":
                c = d.candidates
                record["spearman"].append(_spearman(c.q, env.quality(c.quat_wxyz, c.wrench, state.offset_mm)))
        state = env.execute(state, target[0], target[1], exec_rng, noise=exec_noise)
        trace.append(env.q_star(state))
        if trace[-1] >= env.THRESHOLD:
            record.update(success=True, steps=t)
            break
    record["q_trace"] = [round(v, 4) for v in trace]
    return record


def _summary(method: _Method, rows: list[dict], reachable: np.ndarray, kinds: np.ndarray) -> dict:
    ok = np.array([r["success"] for r in rows])
    steps = np.array([r["steps"] if r["success"] else -1 for r in rows])

    def rate(mask):
        return float(ok[mask].mean()) if mask.any() else None

    def median_steps(mask):
        s = steps[mask & ok]
        return float(np.median(s)) if len(s) else None

    decisions = sum(r["decisions"] for r in rows)
    out = {"method": method.label, "sampler": method.sampler, "n": method.n, "scorer": method.scorer,
           "success_rate": rate(reachable), "success_rate_all": rate(np.ones_like(ok)),
           "median_steps": median_steps(reachable),
           "per_kind": {k: {"starts": int((kinds == k).sum()), "reachable": int((reachable & (kinds == k)).sum()),
                            "success_rate": rate(reachable & (kinds == k)),
                            "median_steps": median_steps(reachable & (kinds == k))} for k in START_KINDS},
           "counts": {"starts": len(rows), "reachable": int(reachable.sum()), "unreachable": int((~reachable).sum()),
                      "successes": int((ok & reachable).sum()), "successes_unreachable": int((ok & ~reachable).sum()),
                      "decisions": int(decisions)},
           "evaluations_per_decision": (sum(r["evaluations"] for r in rows) / decisions) if decisions else 0.0,
           # per start, in order: steps to q* >= 0.5, or None (paired comparisons read these)
           "steps_per_start": [r["steps"] if r["success"] else None for r in rows]}
    secs = [s for r in rows for s in r["seconds"]]
    out["timing"] = {"decision_ms_median": float(np.median(secs) * 1e3) if secs else None}
    rho = np.array([v for r in rows for v in r["spearman"]], dtype=float)
    rho = rho[np.isfinite(rho)]
    if method.scorer == "model":
        out["spearman_q_qstar"] = {"median": float(np.median(rho)) if len(rho) else None,
                                   "mean": float(rho.mean()) if len(rho) else None, "decisions": int(len(rho))}
    return out


def guide_eval(cfg: EvalConfig, stop=None, keep_traces: bool = False):
    """The closed-loop evaluation as a job; returns the JSON-ready result dict."""
    from usdemo.guide.feasible import load_for_run
    from usdemo.model.checkpoint import load_model

    if not cfg.subjects:
        raise ConfigError("name the held-out subjects to evaluate on: --subjects K [K ...]")
    if cfg.starts < 1 or cfg.steps < 1:
        raise ConfigError("--starts and --steps must be >= 1")
    yield Progress("prepare", message="loading the model and the subjects")
    model, ckpt = load_model(cfg.checkpoint)
    check_model_for_guidance(ckpt, cfg.checkpoint)
    names = [parse_sampler_spec(s, cfg.n)[0] for s in cfg.samplers]
    feasible = load_for_run(cfg.checkpoint) if any(n in ("paper", "gmm") for n in names) else None
    envs = {k: PhantomEnv(k, seed=cfg.seed, frame_size=cfg.frame_size, demo_seconds=cfg.demo_seconds) for k in cfg.subjects}
    _held_out_check(ckpt, feasible, envs)
    methods = _methods(cfg, model, ckpt, feasible)
    oracle_reach = Guide(FunctionScorer(lambda q, w, ctx: ctx[0].quality(q, w, ctx[1].offset_mm), "q*"),
                         make_sampler("uniform"), cfg.bound, cfg.reach_n, cfg.seed)
    reach_method = _Method("reach", "uniform", cfg.reach_n, "oracle", oracle_reach)
    rows = {m.label: [] for m in methods}
    starts, reachable, kinds = [], [], []
    t0 = time.perf_counter()
    for j in range(cfg.starts):
        if should_stop(stop):
            yield Progress("stopped", step=j, steps=cfg.starts, message=f"stopped after {j} of {cfg.starts} starts")
            return None
        kind = START_KINDS[j % len(START_KINDS)]
        subject = cfg.subjects[(j // len(START_KINDS)) % len(cfg.subjects)]
        env = envs[subject]
        start = env.start(kind, np.random.default_rng([cfg.seed, j, 11]))
        key = (cfg.seed, j)
        for m in methods:
            rows[m.label].append(_run_one(m, env, start, cfg.steps, key))
        reach = _run_one(reach_method, env, start, cfg.reach_factor * cfg.steps, key, exec_noise=False)["success"]
        reach |= any(rows[m.label][-1]["success"] for m in methods if m.scorer == "oracle")
        starts.append({"start": j, "subject": env.pseudonym, "kind": kind, "q_start": round(env.q_star(start), 4),
                       "reachable": bool(reach)})
        reachable.append(reach), kinds.append(kind)
        yield Progress("step", stage="closed loop", step=j + 1, steps=cfg.starts,
                       message=f"{sum(reachable)} of {j + 1} starts reachable")
    reachable, kinds = np.array(reachable, dtype=bool), np.array(kinds)
    result = {
        "format": "usdemo.guide-eval", "checkpoint": str(cfg.checkpoint), "variant": ckpt["architecture"]["variant"],
        "backbone": ckpt["architecture"]["backbone"], "subjects": [envs[k].pseudonym for k in cfg.subjects],
        "starts": cfg.starts, "steps": cfg.steps, "seed": cfg.seed, "bound": cfg.bound.to_dict(),
        "threshold": PhantomEnv.THRESHOLD, "start_distribution": START_DISTRIBUTION, "execution_noise": EXECUTION_NOISE,
        "reachability": f"an oracle (q*-scored best of {cfg.reach_n} uniform draws, no execution noise, "
                        f"{cfg.reach_factor * cfg.steps} steps) or any oracle method reaches q* >= 0.5",
        "methods": [_summary(m, rows[m.label], reachable, kinds) for m in methods],
        "starts_detail": starts, "seconds": round(time.perf_counter() - t0, 3),
    }
    if keep_traces:
        result["traces"] = {label: [r["q_trace"] for r in rs] for label, rs in rows.items()}
    main = result["methods"][0]
    yield Progress("done", result=result, message=f"{main['method']}: success {_pct(main['success_rate'])} of "
                   f"{main['counts']['reachable']} reachable starts within {cfg.steps} steps")
    return result


def _pct(v) -> str:
    return "n/a" if v is None else f"{100 * v:.0f} %"
