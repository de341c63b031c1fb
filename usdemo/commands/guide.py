"""``usdemo guide | guide-eval | guide-sets``: thin loops over the usdemo.guide jobs.

Importing this module is cheap (no torch); the handlers import the guidance core when they run.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

from usdemo.commands.argtypes import number, positive
from usdemo.errors import ConfigError

SAMPLER_CHOICES = ("paper", "cem", "gmm", "random", "uniform")


def _bound_options(p: argparse.ArgumentParser) -> None:
    p.add_argument("--n", type=number(int, low=1), default=1000, metavar="N",
                   help="candidates scored per decision (default 1000, the paper's)")
    p.add_argument("--bound-deg", type=positive(float), default=10.0, metavar="D",
                   help="largest turn per proposal, geodesic degrees (default 10)")
    p.add_argument("--bound-force", type=positive(float), default=3.0, metavar="N",
                   help="largest change of the force vector per proposal, newtons (default 3; torque: 6 cm lever)")
    p.add_argument("--fz-min", type=number(float, low=0.0), default=1.0, metavar="N",
                   help="minimum contact force Fz of any proposal, newtons (default 1)")
    p.add_argument("--seed", type=int, default=0, metavar="N", help="random seed; same seed, same proposals (default 0)")


# The margin's defaults (usdemo.guide.margin; a test keeps them equal): importing the guide
# package here would load torch for every command.
MARGIN_PASSES, MARGIN_CONFIDENCE, MIN_GAIN = 32, 0.9, 0.01


def _margin_options(p: argparse.ArgumentParser) -> None:
    m = p.add_argument_group("accept rule", "a model's move is proposed only when its gain over where the probe is "
                             "holds in its own dropout samples (docs/guidance.md, the accept rule)")
    m.add_argument("--margin-passes", type=number(int, low=2), default=MARGIN_PASSES, metavar="T",
                   help=f"dropout passes of the model's head per decision (default {MARGIN_PASSES})")
    m.add_argument("--margin-confidence", type=number(float, low=0.5, high=1.0, high_open=True), default=MARGIN_CONFIDENCE,
                   metavar="C", help="move only when the gain is > 0 in at least this fraction of the passes "
                   f"(default {MARGIN_CONFIDENCE:g})")
    m.add_argument("--min-gain", type=number(float, low=0.0, high=1.0), default=MIN_GAIN, metavar="G",
                   help=f"move only when the mean gain in Q is at least this (default {MIN_GAIN:g})")


def add_parsers(sub) -> None:
    """Add guide, guide-eval and guide-sets to an argparse subparsers object."""
    p = sub.add_parser(
        "guide", help="propose the next probe pose and force from a recording or the live rig",
        description="For each chosen frame (or each live frame), sample candidate (pose, force) pairs within a bound "
        "around the measured ones, score them with the trained quality model (the image embedded once per frame) and "
        "propose the best. Samplers: paper (Monte Carlo over the training demonstrations), cem (cross-entropy), gmm "
        "(a mixture fitted to the demonstrations), random (a uniform move, the baseline), uniform (best of N uniform).")
    p.add_argument("checkpoint", metavar="CKPT", help="a trained model, e.g. RUN/best.pt")
    p.add_argument("recording", nargs="?", metavar="REC.h5", help="recording to guide on (not with --live)")
    p.add_argument("--frames", metavar="A:B:STEP", help="frames to guide on, Python slice rules (default: 20 spread frames)")
    p.add_argument("--sampler", choices=SAMPLER_CHOICES, default="cem", help="how candidates are drawn (default cem)")
    _bound_options(p)
    _margin_options(p)
    p.add_argument("--json", metavar="OUT.json", help="write every decision as JSON here")
    p.add_argument("--with-candidates", action="store_true", help="with --json: include every candidate and its Q")
    p.add_argument("--threads", type=number(int, low=1), metavar="N",
                   help="torch CPU threads for the model (default: every core this process may use, less one for the "
                   "rig's devices with --live; one inter-op thread either way)")
    live = p.add_argument_group("live guidance")
    live.add_argument("--live", action="store_true", help="guide on live frames from the rig instead of a recording")
    live.add_argument("--rig", metavar="RIG.toml", help="rig file (docs/rig.md); default: the simulated rig")
    live.add_argument("--simulate", action="store_true", help="use the simulated rig (the default without --rig)")
    live.add_argument("--sim-subject", type=number(int, low=1), default=1, metavar="K", help="simulated rig: phantom subject")
    live.add_argument("--sim-seed", type=int, default=0, metavar="N", help="simulated rig: seed")
    live.add_argument("--igtl-port", type=number(int, low=0, high=65535), default=18945, metavar="P",
                      help="send each proposal over OpenIGTLink on this TCP port (default 18945; 0 picks a free one)")
    live.add_argument("--igtl-host", default="127.0.0.1", metavar="ADDR",
                      help="address to listen on (default 127.0.0.1, this machine only; 0.0.0.0 for every interface)")
    live.add_argument("--no-igtl", action="store_true", help="do not send proposals over OpenIGTLink")
    live.add_argument("--decisions", type=number(int, low=1), metavar="N", help="stop after N proposals")
    live.add_argument("--duration", type=positive(float), metavar="S", help="stop after S seconds (default: Ctrl-C)")
    live.add_argument("--rate", type=positive(float), default=10.0, metavar="HZ", help="at most this many proposals a second (default 10)")
    p.set_defaults(handler="usdemo.commands.guide:guide")

    p = sub.add_parser(
        "guide-eval", help="closed-loop guidance on the phantom: does following the proposals give a good image?",
        description="From bad starts (by pose, by force, or both) on held-out simulated subjects, follow each method's "
        "proposals with execution noise, re-render, and judge with the phantom's q*. Compares the samplers, random, "
        "oracle (the same sampler scoring with q*) and stay; reports success within the steps, median steps, per start "
        "kind, Spearman of Q with q* per candidate set and model evaluations per decision. Starts no oracle can fix "
        "(an unreported slide of the probe) are counted unreachable and reported apart.")
    p.add_argument("checkpoint", metavar="CKPT", help="a trained model, e.g. RUN/best.pt")
    p.add_argument("--subjects", type=number(int, low=1), nargs="+", required=True, metavar="K",
                   help="phantom subjects to evaluate on; none may have been used to train or choose the model")
    p.add_argument("--starts", type=number(int, low=1), default=100, metavar="N", help="bad starts (default 100)")
    p.add_argument("--steps", type=number(int, low=1), default=10, metavar="N", help="proposals followed per start (default 10)")
    p.add_argument("--good-starts", type=number(int, low=0), default=30, metavar="N",
                   help="probes already in a good view: one decision each, which should be stay (default 30)")
    p.add_argument("--sampler", nargs="+", default=["cem"], metavar="NAME[:N]",
                   help="sampler(s) to compare, each with its own N if given, e.g. paper cem:200 (default cem)")
    _bound_options(p)
    _margin_options(p)
    p.add_argument("--json", metavar="OUT.json", help="write the result (every method, the starts) as JSON here")
    p.set_defaults(handler="usdemo.commands.guide:guide_eval")

    p = sub.add_parser(
        "guide-sets", help="make a run's feasible sets D_P, D_F for guidance (training subjects only)",
        description="Training writes RUN/guide_sets.npz; this makes it for a run trained without it, from the run's "
        "training subjects only (read from its checkpoint).")
    p.add_argument("run", metavar="RUN", help="run folder or one of its checkpoints")
    p.add_argument("data", nargs="*", metavar="DATA", help="recordings or study folders (default: those the run was trained on)")
    p.add_argument("--labels", choices=("auto", "merged", "sim"), help="label source (default: the run's)")
    p.set_defaults(handler="usdemo.commands.guide:guide_sets")


def _margin(args):
    from usdemo.guide.margin import MarginRule

    return MarginRule(args.margin_passes, args.margin_confidence, args.min_gain, args.seed)


def _bound(args):
    from usdemo.guide.geometry import Bound

    return Bound(deg=args.bound_deg, force_n=args.bound_force, fz_min=args.fz_min)


def _checkpoint(path: str) -> str:
    p = Path(path)
    if p.is_dir():
        p = p / "best.pt"
    if not p.is_file():
        raise ConfigError(f"checkpoint {p} does not exist (train one with `usdemo train`)")
    return str(p)


def _line(d) -> str:
    where = f"frame {d.frame}: " if d.frame is not None else ""
    return (f"{where}Q {d.current.q:.2f} -> {d.proposed.q:.2f}: {d.advice} "
            f"({d.why}; {d.sampler}, {d.evaluations} evaluations, {d.seconds * 1e3:.1f} ms)")


def _write_json(path: str | None, payload: dict) -> None:
    if path:
        Path(path).write_text(json.dumps(payload, indent=1))
        print(f"wrote {path}")


def guide(args) -> int:
    from usdemo.guide.decision import load_guide
    from usdemo.jobs import run_in_terminal

    if args.live and args.recording:
        raise ConfigError("give either a recording or --live, not both")
    if not args.live and not args.recording:
        raise ConfigError("name a recording to guide on (REC.h5), or use --live for the rig")
    if args.rig and args.simulate:
        raise ConfigError("give either --rig RIG.toml or --simulate, not both")
    if (args.rig or args.simulate) and not args.live:
        raise ConfigError("--rig and --simulate are for --live guidance")
    from usdemo.guide.threads import apply_thread_policy

    apply_thread_policy(args.threads, rig_running=args.live)
    g = load_guide(_checkpoint(args.checkpoint), args.sampler, args.n, _bound(args), args.seed, _margin(args))
    if not args.live:
        from usdemo.guide.jobs import guide_recording

        run = run_in_terminal(guide_recording(g, args.recording, args.frames), desc="guide", unit="frame",
                              on_progress=_print_step)
        _write_json(args.json, run.to_dict(args.with_candidates))
        if run.skipped:
            print(f"{len(run.skipped)} frame(s) without a valid pose or force were skipped")
        return 0
    return _live(args, g)


def _print_step(event) -> None:
    if event.kind == "step" and event.result is not None:
        print(_line(event.result), flush=True)


def _live(args, g) -> int:
    from usdemo.guide.igtl_out import ProposalSender
    from usdemo.guide.live import guide_live, rig_config
    from usdemo.jobs import StopFlag, run_in_terminal

    cfg = rig_config(args.rig, sim_subject=args.sim_subject, sim_seed=args.sim_seed)
    sender = None if args.no_igtl else ProposalSender(args.igtl_port, args.igtl_host)
    stop = StopFlag()
    try:
        if sender is not None:
            host, port = sender.address
            print(f"sending proposals over OpenIGTLink on {host}:{port} (TRANSFORM ProbeTarget, STRING GuideQuality)")
        try:
            run = run_in_terminal(guide_live(g, cfg, sender, args.decisions, args.duration, args.rate, stop),
                                  desc="guide live", unit="proposal",
                                  on_progress=_print_step)
        except KeyboardInterrupt:
            print("stopped")
            return 0
    finally:
        if sender is not None:
            sender.close()
    _write_json(args.json, run.to_dict())
    return 0


def guide_eval(args) -> int:
    from usdemo.guide.closed_loop import EvalConfig
    from usdemo.guide.closed_loop import guide_eval as job
    from usdemo.jobs import run_in_terminal

    cfg = EvalConfig(checkpoint=_checkpoint(args.checkpoint), subjects=tuple(args.subjects), starts=args.starts,
                     steps=args.steps, samplers=tuple(args.sampler), n=args.n, bound=_bound(args), seed=args.seed,
                     margin=_margin(args), good_starts=args.good_starts)
    result = run_in_terminal(job(cfg), desc="guide-eval", unit="start")
    if result is None:
        return 130
    print(f"{result['variant']} on {', '.join(result['subjects'])}: {result['starts']} starts, "
          f"{result['methods'][0]['counts']['reachable']} reachable, {result['steps']} steps")
    print(f"{'method':<16}{'success':>9}{'all':>7}{'steps':>7}{'pose':>7}{'force':>7}{'both':>7}{'evals':>8}{'rho':>7}")
    for m in result["methods"]:
        k = m["per_kind"]
        rho = (m.get("spearman_q_qstar") or {}).get("median")
        print(f"{m['method']:<16}{_pct(m['success_rate']):>9}{_pct(m['success_rate_all']):>7}{_num(m['median_steps']):>7}"
              f"{_pct(k['pose']['success_rate']):>7}{_pct(k['force']['success_rate']):>7}{_pct(k['both']['success_rate']):>7}"
              f"{m['evaluations_per_decision']:>8.0f}{_num(rho, 2):>7}")
    good = result["good_views"]["summary"]
    if good:
        print(f"\non {len(result['good_views']['starts'])} probes already in a good view, one decision each:")
        print(f"{'method':<16}{'stay':>9}{'still good':>12}")
        for g in good:
            print(f"{g['method']:<16}{_pct(g['stay']['rate']):>9}{_pct(g['still_good']['rate']):>12}")
    _write_json(args.json, result)
    return 0


def _pct(v) -> str:
    return "-" if v is None else f"{100 * v:.0f}%"


def _num(v, digits: int = 1) -> str:
    return "-" if v is None else f"{v:.{digits}f}"


def guide_sets(args) -> int:
    from usdemo.guide.feasible import make_for_run

    run = Path(args.run)
    ckpt = run / "best.pt" if run.is_dir() else run
    path, sets = make_for_run(_checkpoint(str(ckpt)), list(args.data) or None, args.labels)
    d = sets.describe()
    print(f"wrote {path}: {d['samples']} demonstrated states ({d['good']} good) of {', '.join(d['subjects'])}")
    return 0
