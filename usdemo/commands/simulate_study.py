"""``usdemo simulate-study``: a whole simulated study, ready for ``usdemo train DIR``."""

from __future__ import annotations

from usdemo.commands.argtypes import frame_size, positive


def add_parser(sub) -> None:
    p = sub.add_parser(
        "simulate-study",
        help="simulate a whole study: one recording per subject, annotators' labels, merged votes",
        description="Write a new study folder: one simulated scan per phantom subject (24 habitus presets, "
        "then seeded draws), the simulated annotators' label journals and their merged vote, so that "
        "`usdemo train DIR` can train on it at once.",
    )
    p.add_argument("folder", metavar="DIR", help="study folder to create (new or empty)")
    p.add_argument("--subjects", type=positive(int), default=24, metavar="N", help="number of subjects (default 24)")
    p.add_argument("--seconds", type=positive(float), default=60.0, metavar="S", help="seconds per scan (default 60)")
    p.add_argument("--annotators", type=positive(int), default=3, metavar="K", help="simulated annotators (default 3)")
    p.add_argument("--seed", type=int, default=0, metavar="K", help="population seed: the same seed gives the same study")
    p.add_argument("--size", type=frame_size, default=(320, 240), metavar="WxH", help="frame size (default 320x240)")
    p.add_argument("--video-fps", type=positive(float), default=30.0, metavar="HZ", help="frame rate (default 30)")
    p.set_defaults(handler="usdemo.commands.simulate_study:run")


def run(args) -> int:
    from usdemo.jobs import run_in_terminal
    from usdemo.sim.study import simulate_study

    job = simulate_study(args.folder, subjects=args.subjects, seconds=args.seconds, annotators=args.annotators,
                         seed=args.seed, size=tuple(args.size), video_fps=args.video_fps)
    result = run_in_terminal(job, desc="simulate-study", unit="frame")
    for name, share in result.good_share.items():
        print(f"{name}: {share:.1%} good (phantom), {result.merged_good_share.get(name, float('nan')):.1%} good (merged votes)")
    overall = sum(result.good_share.values()) / max(len(result.good_share), 1)
    print(f"wrote {len(result.recordings)} recordings to {result.root}: {overall:.1%} of frames good; "
          f"phantom {result.phantom_version}; train with `usdemo train {result.root}`")
    return 0
