"""Closed-loop evaluation on the phantom: does following the proposals give a good image?

From bad starts on held-out subjects (usdemo.guide.phantom_env), each method proposes,
the simulated hand executes with noise, the phantom re-renders, and q* judges the new
state. Methods, on the same starts and execution-noise seeds:

- each requested sampler scoring with the model's Q (``cem``, ``paper``, ``cem:200`` ...),
  for every model given (one checkpoint, or several trained on the same subjects);
- ``oracle``: the same sampler scoring with q* itself (knowing even the unreported slide);
- floors: ``stay`` (hold the probe); ``random`` (one uniform move within the bound,
  always taken); ``random-accept`` (one uniform candidate, taken only when the model
  prefers it to where the probe is: the samplers' own accept rule).

Every method runs all ``steps``. A start *succeeds* when the method ends in a good
state: q* >= 0.5 after the last step and after the one before (a good image held,
not touched once by luck); ``first_good`` is the step it first got there.

*Reachability* is decided before any method runs and without them: the best q* that any
state within the steps' total bound (``steps`` times the angle and force bounds) reaches
from the start, at the start's actual (unreported) slide and with no execution noise,
found by a cross-entropy search on q* (``reach_n`` evaluations) refined around its best.
A start is reachable when that best q* >= 0.5; every start's best q* is reported, and
rates are given over the reachable starts and over all.

*Good views* (``good_starts``): a probe already in a good view (a good demonstrated view
with the same unreported slide, q* >= 0.5) must be left there. Each method makes one
decision from it and the hand executes it once; reported per method: how often it said
stay, and how often the view was still good after that step.

Rates carry Wilson 95 %
intervals; methods are compared on the same starts with McNemar's exact test
(:func:`summarize`).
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
from usdemo.guide.geometry import Bound, ProbeState
from usdemo.guide.margin import MarginRule
from usdemo.guide.phantom_env import EXECUTION_NOISE, START_DISTRIBUTION, START_KINDS, PhantomEnv
from usdemo.guide.samplers import SAMPLERS, CemSampler, make_sampler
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
    starts: int = 100  # kinds and subjects in turn
    steps: int = 10
    samplers: tuple[str, ...] = ("cem",)
    n: int = 1000
    bound: Bound = dataclasses.field(default_factory=Bound)
    seed: int = 0
    frame_size: tuple[int, int] = (240, 320)  # (H, W): the simulated recordings' default
    reach_n: int = 4000
    demo_seconds: float = 120.0
    more_checkpoints: tuple[str, ...] = ()  # other models trained on the same subjects, evaluated on the same starts
    margin: MarginRule | None = None  # the accept rule's margin for the model's methods (None: its defaults, seeded by seed)
    good_starts: int = 0  # probes already in a good view (subjects in turn): one decision each, stay or move

    def margin_rule(self) -> MarginRule:
        return self.margin if self.margin is not None else MarginRule(seed=self.seed)


@dataclasses.dataclass
class _Method:
    label: str
    sampler: str
    n: int
    scorer: str  # "model", "oracle" or "none"
    guide: Guide | None = None
    model: str = ""  # the model's label, for methods that score with one


def _held_out_check(ckpt: dict, feasible, envs: dict) -> None:
    split = ckpt.get("split") or {}
    seen = set(split.get("train_subjects") or []) | set(split.get("val_subjects") or [])
    if feasible is not None:
        seen |= set(feasible.subjects)
    used = sorted(set(e.pseudonym for e in envs.values()) & seen)
    if used:
        raise ConfigError(f"{', '.join(used)} took part in training this model (training or checkpoint choice): "
                          f"guide-eval uses held-out subjects only; its subjects were {', '.join(sorted(seen))}")


def _oracle_scorer() -> FunctionScorer:
    return FunctionScorer(lambda q, w, ctx: ctx[0].quality(q, w, ctx[1].offset_mm), "q*")


def _methods(cfg: EvalConfig, models: list[tuple[str, object, dict]], feasible) -> list[_Method]:
    """Per model: its samplers and random-accept; then the model-free methods once."""
    specs = [parse_sampler_spec(s, cfg.n) for s in cfg.samplers]
    labels = list(cfg.samplers)
    methods = []
    for name_m, model, ckpt in models:
        prefix = f"{name_m} " if len(models) > 1 else ""
        scorer = ModelScorer(model, image_size=ckpt["architecture"].get("image_size"))
        for (name, n), label in zip(specs, labels):
            if name == "random":
                continue
            methods.append(_Method(prefix + label, name, n, "model", Guide(
                scorer, make_sampler(name, feasible, cfg.seed), cfg.bound, n, cfg.seed, cfg.margin_rule()), name_m))
        methods.append(_Method(prefix + "random-accept", "uniform", 1, "model",
                               Guide(scorer, make_sampler("uniform"), cfg.bound, 1, cfg.seed, cfg.margin_rule()), name_m))
    for (name, n), label in zip(specs, labels):
        if name == "random":
            continue
        methods.append(_Method("oracle" if len(specs) == 1 else f"oracle-{label}", name, n, "oracle",
                               Guide(_oracle_scorer(), make_sampler(name, feasible, cfg.seed), cfg.bound, n, cfg.seed)))
    scorer = ModelScorer(models[0][1], image_size=models[0][2]["architecture"].get("image_size"))
    methods.append(_Method("random", "random", 1, "none", Guide(scorer, make_sampler("random"), cfg.bound, 1, cfg.seed)))
    methods.append(_Method("stay", "stay", 0, "none"))
    return methods


def _spearman(q: np.ndarray, truth: np.ndarray) -> float:
    if len(q) < 3 or np.ptp(q) == 0 or np.ptp(truth) == 0:
        return math.nan
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        return float(stats.spearmanr(q, truth).statistic)


def total_bound(bound: Bound, steps: int) -> Bound:
    """Where ``steps`` moves within ``bound`` can take the probe."""
    return Bound(min(180.0, bound.deg * steps), bound.force_n * steps, bound.fz_min, bound.lever_m)


def reachability(env: PhantomEnv, start, bound: Bound, steps: int, n: int, seed_key) -> dict:
    """The best q* within the steps' total bound of ``start``, at its actual slide, no noise.

    Depends on the start alone (never on a method): a cross-entropy search on q* over
    the total bound (``n`` evaluations), then a second one around its best (n / 4)."""
    rng = np.random.default_rng([*seed_key, 91])
    region = total_bound(bound, steps)
    here = ProbeState.of(start.quat_wxyz, start.wrench)
    scorer = _oracle_scorer()
    scorer.begin(None, (env, start))
    wide = CemSampler(iterations=8).propose(here, scorer, region, int(n), rng)
    i = int(np.argmax(wide.q))
    best = ProbeState.of(wide.quat_wxyz[i], wide.wrench[i])
    near = CemSampler(iterations=4).propose(best, scorer, Bound(min(bound.deg, region.deg), bound.force_n, bound.fz_min,
                                                                bound.lever_m), max(8, int(n) // 4), rng)
    inside = region.contains(here, near.quat_wxyz, near.wrench)
    q_best = max(float(wide.q[i]), float(near.q[inside].max()) if inside.any() else -1.0)
    return {"best_q": round(q_best, 4), "reachable": bool(q_best >= env.THRESHOLD)}


def _run_one(method: _Method, env: PhantomEnv, start, steps: int, seed_key, exec_noise: bool = True) -> dict:
    exec_rng = np.random.default_rng([*seed_key, 23])
    samp_rng = np.random.default_rng([*seed_key, 37, sum(map(ord, method.label))])
    state, trace = start, [env.q_star(start)]
    record = {"evaluations": 0, "decisions": 0, "moves": 0, "seconds": [], "spearman": []}
    for _ in range(1, steps + 1):
        if method.guide is None:  # stay: hold the probe where it is
            target = (state.quat_wxyz, state.wrench)
        else:
            # the random move's Q is reported like any proposal's, so it sees the image too
            image = env.render(state) if isinstance(method.guide.scorer, ModelScorer) else None
            d = method.guide.decide(image, state.quat_wxyz, state.wrench, context=(env, state), rng=samp_rng)
            target = (d.proposed.quat_wxyz, d.proposed.wrench)
            record["evaluations"] += d.evaluations if method.scorer != "none" else 0
            record["decisions"] += 1
            record["moves"] += int(d.accepted)
            record["seconds"].append(d.seconds)
            if method.scorer == "model" and method.n > 1:
                c = d.candidates
                record["spearman"].append(_spearman(c.q, env.quality(c.quat_wxyz, c.wrench, state.offset_mm)))
        state = env.execute(state, target[0], target[1], exec_rng, noise=exec_noise)
        trace.append(env.q_star(state))
    record.update(success_rule(trace, env.THRESHOLD))
    record["q_trace"] = [round(v, 4) for v in trace]
    return record


def _good_view_one(method: _Method, env: PhantomEnv, state, seed_key) -> dict:
    """One decision from a good view, executed once: did the method stay, and is the view still good?"""
    exec_rng = np.random.default_rng([*seed_key, 29])
    samp_rng = np.random.default_rng([*seed_key, 41, sum(map(ord, method.label))])
    if method.guide is None:
        stayed, target = True, (state.quat_wxyz, state.wrench)
    else:
        image = env.render(state) if isinstance(method.guide.scorer, ModelScorer) else None
        d = method.guide.decide(image, state.quat_wxyz, state.wrench, context=(env, state), rng=samp_rng)
        stayed, target = not d.accepted, (d.proposed.quat_wxyz, d.proposed.wrench)
    after = env.execute(state, target[0], target[1], exec_rng)
    return {"stayed": bool(stayed), "q_after": round(env.q_star(after), 4)}


def good_views_summary(starts: list[dict], records: dict[str, list[dict]], threshold: float = PhantomEnv.THRESHOLD) -> list[dict]:
    """Per method, over probes already in a good view: how often it said stay, and how often the view was still
    good (q* >= threshold) after its one step; Wilson intervals."""
    out = []
    everyone = np.ones(len(starts), dtype=bool)
    for label, rs in records.items():
        stayed = np.array([r["stayed"] for r in rs], dtype=bool)
        kept = np.array([r["q_after"] >= threshold for r in rs], dtype=bool)
        out.append({"method": label, "stay": _rate(stayed, everyone), "still_good": _rate(kept, everyone),
                    "median_q_after": float(np.median([r["q_after"] for r in rs])) if rs else None})
    return out


def success_rule(trace, threshold: float = PhantomEnv.THRESHOLD) -> dict:
    """A good state held: q* >= threshold after the last step and the one before.
    ``trace`` is q* at the start and after each step; ``first_good``: the first step at
    or above the threshold (None if never)."""
    good = [t for t, q in enumerate(trace) if t >= 1 and q >= threshold]
    held = len(trace) >= 3 and trace[-1] >= threshold and trace[-2] >= threshold
    return {"success": bool(held), "first_good": good[0] if good else None, "final_q": round(float(trace[-1]), 4)}


def wilson(successes: int, n: int) -> list[float] | None:
    """Wilson score 95 % interval of a rate."""
    if n == 0:
        return None
    from statsmodels.stats.proportion import proportion_confint

    lo, hi = proportion_confint(successes, n, alpha=0.05, method="wilson")
    return [float(lo), float(hi)]


def mcnemar(a: list[bool], b: list[bool]) -> dict:
    """McNemar's exact test of two methods on the same starts."""
    a, b = np.asarray(a, dtype=bool), np.asarray(b, dtype=bool)
    only_a, only_b = int((a & ~b).sum()), int((~a & b).sum())
    if only_a + only_b == 0:
        p = 1.0
    else:
        p = float(stats.binomtest(only_a, only_a + only_b, 0.5).pvalue)
    return {"only_first": only_a, "only_second": only_b, "p": p, "n": int(len(a))}


def _rate(ok: np.ndarray, mask: np.ndarray) -> dict:
    n, k = int(mask.sum()), int((ok & mask).sum())
    return {"rate": (k / n) if n else None, "successes": k, "n": n, "ci95": wilson(k, n)}


def summarize(starts: list[dict], records: dict[str, list[dict]], methods: list[dict],
              compare: list[tuple[str, str]] | None = None) -> dict:
    """Rates (Wilson intervals) over reachable and all starts, per kind and subject, and
    McNemar between methods, from the per-start records of every method (any number of
    folds concatenated, the same starts in the same order for every method)."""
    reachable = np.array([s["reachable"] for s in starts], dtype=bool)
    kinds = np.array([s["kind"] for s in starts])
    subjects = np.array([s["subject"] for s in starts])
    out = []
    for m in methods:
        rows = records[m["method"]]
        ok = np.array([r["success"] for r in rows], dtype=bool)
        first = np.array([r["first_good"] if r["first_good"] is not None else -1 for r in rows])
        decisions = sum(r["decisions"] for r in rows)
        held_steps = first[ok & reachable & (first >= 0)]
        row = {**m, "success_rate": _rate(ok, reachable)["rate"], "reachable": _rate(ok, reachable),
               "all": _rate(ok, np.ones_like(ok)), "success_rate_all": _rate(ok, np.ones_like(ok))["rate"],
               "median_steps": float(np.median(held_steps)) if len(held_steps) else None,
               "per_kind": {k: {"starts": int((kinds == k).sum()), **_rate(ok, reachable & (kinds == k)),
                                "success_rate": _rate(ok, reachable & (kinds == k))["rate"],
                                "reachable": int((reachable & (kinds == k)).sum())} for k in START_KINDS},
               "per_subject": {str(s): _rate(ok, reachable & (subjects == s)) for s in sorted(set(subjects.tolist()))},
               "counts": {"starts": len(rows), "reachable": int(reachable.sum()), "unreachable": int((~reachable).sum()),
                          "successes": int((ok & reachable).sum()), "successes_unreachable": int((ok & ~reachable).sum()),
                          "decisions": int(decisions), "moves": int(sum(r["moves"] for r in rows))},
               "evaluations_per_decision": (sum(r["evaluations"] for r in rows) / decisions) if decisions else 0.0,
               "first_good_per_start": [r["first_good"] for r in rows],
               "success_per_start": ok.tolist()}
        secs = [s for r in rows for s in r["seconds"]]
        row["timing"] = {"decision_ms_median": float(np.median(secs) * 1e3) if secs else None}
        rho = np.array([v for r in rows for v in r["spearman"]], dtype=float)
        rho = rho[np.isfinite(rho)]
        if m["scorer"] == "model" and m["n"] > 1:
            row["spearman_q_qstar"] = {"median": float(np.median(rho)) if len(rho) else None,
                                       "mean": float(rho.mean()) if len(rho) else None, "decisions": int(len(rho))}
        out.append(row)
    tests = []
    for a, b in compare or []:
        if a in records and b in records:
            sa = [r["success"] for r, ok in zip(records[a], reachable) if ok]
            sb = [r["success"] for r, ok in zip(records[b], reachable) if ok]
            tests.append({"first": a, "second": b, "on": "reachable starts", **mcnemar(sa, sb)})
    return {"methods": out, "mcnemar": tests}


def model_label(ckpt: dict) -> str:
    """A model's name in the evaluation: its variant, and its objective where not the paper's (net4-move)."""
    arch = ckpt["architecture"]
    objective = arch.get("objective", "paper")
    return arch["variant"] if objective == "paper" else f"{arch['variant']}-{objective}"


def guide_eval(cfg: EvalConfig, stop=None, keep_traces: bool = False):
    """The closed-loop evaluation as a job; returns the JSON-ready result dict (with
    ``records``: every method's per-start records, for merging runs with :func:`summarize`)."""
    from usdemo.guide.feasible import load_for_run
    from usdemo.model.checkpoint import load_model

    if not cfg.subjects:
        raise ConfigError("name the held-out subjects to evaluate on: --subjects K [K ...]")
    if cfg.starts < 1 or cfg.steps < 2:
        raise ConfigError("--starts must be >= 1 and --steps >= 2 (success is a good state held for two steps)")
    yield Progress("prepare", message="loading the model and the subjects")
    models = []
    for path in (cfg.checkpoint, *cfg.more_checkpoints):
        model, ckpt = load_model(path)
        # the evaluation judges flat models too (they are what it must tell apart): never refused for it
        check_model_for_guidance(ckpt, path, allow_flat=True)
        models.append((model_label(ckpt), model, ckpt))
    if len({m[0] for m in models}) != len(models):
        raise ConfigError("the models evaluated together must differ in variant or objective")
    names = [parse_sampler_spec(s, cfg.n)[0] for s in cfg.samplers]
    feasible = load_for_run(cfg.checkpoint) if any(n in ("paper", "gmm") for n in names) else None
    envs = {k: PhantomEnv(k, seed=cfg.seed, frame_size=cfg.frame_size, demo_seconds=cfg.demo_seconds) for k in cfg.subjects}
    for _, _, ckpt in models:
        _held_out_check(ckpt, feasible, envs)
    methods = _methods(cfg, models, feasible)
    rows = {m.label: [] for m in methods}
    starts = []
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
        reach = reachability(env, start, cfg.bound, cfg.steps, cfg.reach_n, key)  # before, and apart from, any method
        for m in methods:
            rows[m.label].append(_run_one(m, env, start, cfg.steps, key))
        starts.append({"start": j, "subject": env.pseudonym, "kind": kind, "q_start": round(env.q_star(start), 4),
                       "slide_mm": [round(float(v), 3) for v in start.offset_mm], **reach})
        yield Progress("step", stage="closed loop", step=j + 1, steps=cfg.starts,
                       message=f"{sum(s['reachable'] for s in starts)} of {j + 1} starts reachable")
    good_starts, good_rows = [], {m.label: [] for m in methods}
    for j in range(cfg.good_starts):
        if should_stop(stop):
            yield Progress("stopped", step=j, steps=cfg.good_starts, message=f"stopped after {j} good views")
            return None
        env = envs[cfg.subjects[j % len(cfg.subjects)]]
        start = env.good_start(np.random.default_rng([cfg.seed, j, 13]))
        for m in methods:
            good_rows[m.label].append(_good_view_one(m, env, start, (cfg.seed, j, 1)))
        good_starts.append({"start": j, "subject": env.pseudonym, "q_start": round(env.q_star(start), 4)})
        yield Progress("step", stage="good views", step=j + 1, steps=cfg.good_starts,
                       message=f"{j + 1} of {cfg.good_starts} good views")
    described = [{"method": m.label, "sampler": m.sampler, "n": m.n, "scorer": m.scorer, "model": m.model}
                 for m in methods]
    model_methods = [m.label for m in methods if m.scorer == "model"]
    compare = [(a, b) for a in model_methods for b in ("stay", "random")]
    summary = summarize(starts, rows, described, compare)
    result = {
        "format": "usdemo.guide-eval", "checkpoint": str(cfg.checkpoint), "variant": models[0][0],
        "variants": [m[0] for m in models], "checkpoints": [str(cfg.checkpoint), *map(str, cfg.more_checkpoints)],
        "sensitivity": {m[0]: m[2].get("sensitivity") for m in models},  # usdemo.model.sensitivity, None if unrecorded
        "backbone": models[0][2]["architecture"]["backbone"], "subjects": [envs[k].pseudonym for k in cfg.subjects],
        "starts": cfg.starts, "steps": cfg.steps, "seed": cfg.seed, "bound": cfg.bound.to_dict(),
        "margin": dataclasses.asdict(cfg.margin_rule()),
        "threshold": PhantomEnv.THRESHOLD, "start_distribution": START_DISTRIBUTION, "execution_noise": EXECUTION_NOISE,
        "reachability": (f"the best q* within {cfg.steps} x the bound of the start, at its slide, without execution "
                         f"noise (a cross-entropy search on q*, {cfg.reach_n} evaluations, refined), >= "
                         f"{PhantomEnv.THRESHOLD}"),
        "success": "q* >= 0.5 after the last step and the one before",
        **summary, "starts_detail": starts, "seconds": round(time.perf_counter() - t0, 3),
        "good_views": {"starts": good_starts, "records": good_rows,
                       "summary": good_views_summary(good_starts, good_rows) if good_starts else []},
        "records": {label: [{k: v for k, v in r.items() if k not in ("seconds", "q_trace")} |
                            {"seconds": [round(x, 5) for x in r["seconds"]]} for r in rs] for label, rs in rows.items()},
    }
    if keep_traces:
        result["traces"] = {label: [r["q_trace"] for r in rs] for label, rs in rows.items()}
    main = result["methods"][0]
    yield Progress("done", result=result, message=f"{main['method']}: success {_pct(main['success_rate'])} of "
                   f"{main['counts']['reachable']} reachable starts within {cfg.steps} steps")
    return result


def _pct(v) -> str:
    return "n/a" if v is None else f"{100 * v:.0f} %"
