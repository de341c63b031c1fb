"""``usdemo labels import|export|merge|report|simulate``: frame labels from the command line.

Each handler takes the parsed ``argparse.Namespace`` and drives usdemo.annotate, the
same core the Annotate tab uses.
"""

from __future__ import annotations

import json
from pathlib import Path

from usdemo.commands.argtypes import number
from usdemo.errors import ConfigError


def _role(args) -> str:
    return "adjudicator" if getattr(args, "as_adjudicator", False) else "annotator"


def _open_ref(recording: str, study):
    from usdemo.annotate import LabelStore, RecordingRef

    return RecordingRef.from_recording(recording), LabelStore.for_recording(recording, study)


def run_import(args) -> int:
    from usdemo.annotate import ABSENT, read_label_csv, runs_of, validate_name

    validate_name(args.annotator, _role(args))
    ref, store = _open_ref(args.recording, args.study)
    # Validate the whole file before opening the journal: nothing is half-imported.
    wanted = read_label_csv(args.csv, ref.n_frames)
    n_rows = int((wanted != ABSENT).sum())
    if n_rows == 0 and not args.replace:
        raise ConfigError(f"{args.csv} has no label rows; nothing to import")
    with store.open(ref, args.annotator, _role(args)) as labels:
        runs = runs_of(wanted, keep_absent=args.replace)
        op = labels.set_runs(runs, source=f"import:{Path(args.csv).name}") if runs else None
        counts = labels.counts()
    what = "replaced all labels with" if args.replace else "imported"
    print(
        f"{what} {n_rows} labels from {args.csv} as {_role(args)} {args.annotator} "
        f"({'one undoable action' if op else 'nothing changed'}); {counts['labelled']} of {counts['total']} "
        f"frames labelled ({counts['good']} good, {counts['bad']} unacceptable) -> {labels.path}"
    )
    return 0


def run_export(args) -> int:
    from usdemo.annotate import validate_name, write_label_csv

    validate_name(args.annotator, _role(args))
    ref, store = _open_ref(args.recording, args.study)
    labels = store.read(ref, args.annotator, _role(args))
    n = write_label_csv(args.csv, labels.labels)
    print(f"wrote {n} labels of {args.annotator} ({ref.n_frames} frames) to {args.csv}")
    return 0


def _csv_target(template: str | None, recording: str, n_recordings: int) -> Path | None:
    if template is None:
        return None
    if n_recordings > 1 and "{stem}" not in template:
        raise ConfigError("with several recordings, --csv must contain {stem} (e.g. --csv merged-{stem}.csv) so each gets its own file")
    return Path(template.replace("{stem}", Path(recording).stem))


def run_merge(args) -> int:
    from usdemo.annotate import VoteRule, merge_and_save, write_merged_csv

    rule = VoteRule(min_votes=args.min_votes, missing=args.missing)
    targets = [_csv_target(args.csv, r, len(args.recordings)) for r in args.recordings]
    items = [_open_ref(r, args.study) for r in args.recordings]
    adjudicators = [] if args.no_adjudication else (args.adjudicator or None)
    saved = merge_and_save(items, args.method, rule, args.annotator or None, adjudicators, args.min_confidence)
    summary = []
    for recording, target, s in zip(args.recordings, targets, saved):
        if target is not None:
            write_merged_csv(target, s.result.labels)
        summary.append({**s.sidecar, "recording": recording, "csv_out": str(target) if target else None, "merged_csv": str(s.csv_path)})
    if args.json:
        print(json.dumps(summary if len(summary) > 1 else summary[0], indent=2))
        return 0
    for entry in summary:
        c = entry["counts"]
        reasons = ", ".join(f"{n} {k}" for k, n in sorted(c["by_source"].items()))
        print(f"{entry['recording']}: {c['good']} good, {c['bad']} unacceptable, {c['undecided']} undecided of {c['frames']} frames ({reasons})")
        decided = c["by_source"].get("adjudicated", 0) + c["by_source"].get("adjudicators-disagree", 0)
        by = f"; {decided} frames decided by {', '.join(d['name'] for d in entry['adjudicators'])}" if decided and entry.get("adjudicators") else ""
        print(f"  merged by {entry['method']} of {', '.join(d['name'] for d in entry['annotators'])}{by} -> {entry['merged_csv']}" + (f" and {entry['csv_out']}" if entry["csv_out"] else ""))
    ds = summary[0]["dawid_skene"]
    if ds:
        print(f"Dawid-Skene ({ds['iterations']} iterations, prior good {ds['prior_good']:.3f}):")
        for name, est in ds["annotators"].items():
            print(f"  {name:<20} sensitivity {est['sensitivity']:.3f}  specificity {est['specificity']:.3f}")
    return 0


def _fmt(value) -> str:
    return "n/a" if value is None else f"{value:.3f}"


def _runs(disagreements: list[dict]):
    """Consecutive frames with the same labels, as (session, start, stop, labels)."""
    from usdemo.runs import find_runs

    keys = [(d.get("session_id"), tuple(sorted(d["labels"].items()))) for d in disagreements]
    frames = [d["frame"] for d in disagreements]
    return [[keys[s], frames[s], frames[e - 1] + 1] for s, e in find_runs(keys, frames)]


def run_report(args) -> int:
    from usdemo.annotate import pooled_report

    parts = []
    for recording in args.recordings:
        ref, store = _open_ref(recording, args.study)
        names, matrix = store.matrix(ref, args.annotator or None)
        if len(names) < 2:
            raise ConfigError(f"{recording}: agreement needs labels from at least two annotators, found {len(names)} ({', '.join(names) or 'none'})")
        parts.append((ref.session_id, names, matrix))
    report = pooled_report(parts)
    for entry, recording in zip(report["recordings"], args.recordings):
        entry["recording"] = recording
    if args.json:
        print(json.dumps(report, indent=2))
        return 0
    scope = args.recordings[0] if len(args.recordings) == 1 else f"{len(args.recordings)} recordings pooled"
    print(f"agreement, {scope}: {report['n_frames_pairable']} frames with >= 2 labels of {report['n_frames']}")
    from usdemo.annotate.agreement import summary_lines

    for term, value, meaning in summary_lines(report):
        print(f"  {term:<20} {_fmt(value)}   {meaning}")
    print(f"  {'':<20} all agree on {_fmt(report['full_agreement'])} of the frames; "
          f"{report['n_frames_complete']} frames were labelled by everyone")
    print(f"  share of 'good'     {_fmt(report['prevalence_good'])}")
    for p in report["pairs"]:
        a, b = p["annotators"]
        print(f"  {a} vs {b}: {p['n_frames']} frames, agreement {_fmt(p['raw_agreement'])}, Cohen's kappa {_fmt(p['cohen_kappa'])}, AC1 {_fmt(p['gwet_ac1'])}")
    for name, c in report["per_annotator"].items():
        print(f"  {name:<20} {c['n_labelled']:>7} labelled ({_fmt(c['coverage'])} of frames), {c['n_good']} good, rate of good {_fmt(c['rate_good'])}")
    runs = _runs(report["disagreements"])
    print(f"  {report['n_disagreements']} frames in disagreement, in {len(runs)} runs" + (":" if runs and args.max_disagreements else ""))
    for (session, labels), start, stop in runs[: args.max_disagreements]:
        where = f"{session[:8]} " if len(args.recordings) > 1 else ""
        said = ", ".join(f"{n}={'-' if v is None else v}" for n, v in labels)
        frames = f"frame {start}" if stop - start == 1 else f"frames {start}-{stop - 1}"
        print(f"    {where}{frames}: {said}")
    if len(runs) > args.max_disagreements > 0:
        print(f"    ... {len(runs) - args.max_disagreements} more runs (--json lists them all)")
    return 0


def run_simulate(args) -> int:
    from usdemo.annotate import LabelStore, RecordingRef
    from usdemo.sim.annotators import simulate_annotators

    names = simulate_annotators(args.recording, n=args.annotators, seed=args.seed, study=args.study)
    ref = RecordingRef.from_recording(args.recording)
    store = LabelStore.for_recording(args.recording, args.study)
    for name in names:
        labels = store.read(ref, name)
        c = labels.counts()
        print(f"{name:<14} labelled {c['labelled']} of {c['total']} frames ({c['good']} good) in {len(labels.ops)} actions -> {labels.path}")
    return 0


def _count(text: str, least: int = 1) -> int:
    return number(int, low=least)(text)


_count0 = number(int, low=0)
_probability = number(float, low=0.5, high=1.0, high_open=True)


def add_parser(sub) -> None:
    """Add ``labels`` and its subcommands to the CLI's subparsers (called by usdemo.cli)."""
    p = sub.add_parser(
        "labels",
        help="import, export, merge and measure frame labels",
        description="Frame labels (1 good, 0 unacceptable) by several annotators: each person's labels "
        "are an append-only journal under <study>/labels/<session_id>/ (the study defaults to the "
        "recording's folder). See docs/annotation.md.",
    )
    cmds = p.add_subparsers(dest="labels_command", metavar="ACTION", required=True)

    def common(q, many: bool = False):
        if many:
            q.add_argument("recordings", nargs="+", metavar="REC.h5")
        else:
            q.add_argument("recording", metavar="REC.h5")
        q.add_argument("--study", metavar="DIR", help="study folder holding labels/ (default: the recording's folder)")

    q = cmds.add_parser("import", help="add labels from a CSV (frame_index,label) as one undoable action")
    common(q)
    q.add_argument("--annotator", required=True, metavar="NAME", help="whose labels these are")
    q.add_argument("--csv", required=True, metavar="FILE", help="CSV with columns frame_index,label (1 or 0)")
    q.add_argument("--replace", action="store_true", help="clear this annotator's labels of frames the CSV does not list")
    q.add_argument("--as-adjudicator", action="store_true", help="import adjudication decisions of NAME instead")
    q.set_defaults(handler="usdemo.commands.labels:run_import")

    q = cmds.add_parser("export", help="write one annotator's labels to a CSV (frame_index,label)")
    common(q)
    q.add_argument("--annotator", required=True, metavar="NAME")
    q.add_argument("--csv", required=True, metavar="FILE")
    q.add_argument("--as-adjudicator", action="store_true", help="export adjudication decisions of NAME")
    q.set_defaults(handler="usdemo.commands.labels:run_export")

    q = cmds.add_parser("merge", help="merge annotators' labels (vote or Dawid-Skene) into the file training reads")
    common(q, many=True)
    q.add_argument("--method", choices=("vote", "dawid-skene"), default="vote", help="default vote")
    q.add_argument("--csv", metavar="OUT", help="also write frame_index,label (1, 0 or undecided); with several recordings OUT must contain {stem}")
    q.add_argument("--annotator", action="append", metavar="NAME", help="merge only these (repeat; default everyone)")
    q.add_argument("--min-votes", type=_count, default=2, metavar="N", help="frames with fewer votes stay undecided (default 2)")
    q.add_argument("--missing", choices=("ignore", "bad", "undecided"), default="ignore",
                   help="a missing label: is no vote (ignore, default), counts as 0 (bad), or leaves the frame undecided")
    q.add_argument("--adjudicator", action="append", metavar="NAME", help="apply only these adjudicators' decisions (default all)")
    q.add_argument("--no-adjudication", action="store_true", help="ignore adjudication decisions")
    q.add_argument("--min-confidence", type=_probability, default=0.5, metavar="P",
                   help="Dawid-Skene: frames whose posterior is below P stay undecided (default 0.5)")
    q.add_argument("--json", action="store_true", help="print the merge record as JSON")
    q.set_defaults(handler="usdemo.commands.labels:run_merge")

    q = cmds.add_parser("report", help="agreement between annotators: kappas, alpha, AC1, disagreements")
    common(q, many=True)
    q.add_argument("--annotator", action="append", metavar="NAME", help="only these annotators (repeat; default everyone)")
    q.add_argument("--json", action="store_true", help="machine-readable output")
    q.add_argument("--max-disagreements", type=_count0, default=20, metavar="N", help="runs of disagreement to list (default 20)")
    q.set_defaults(handler="usdemo.commands.labels:run_report")

    q = cmds.add_parser("simulate", help="simulated annotators of different reliability label a simulated recording")
    common(q)
    q.add_argument("--annotators", type=_count, default=3, metavar="N", help="how many (default 3)")
    q.add_argument("--seed", type=int, default=0, metavar="N", help="random seed (default 0)")
    q.set_defaults(handler="usdemo.commands.labels:run_simulate")
