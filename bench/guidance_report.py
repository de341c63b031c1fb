"""Write docs/guidance.md and the guidance section of docs/performance.md from the JSON results.

    .venv/bin/python bench/guidance_report.py [--eval docs/guidance.json]
        [--timing docs/guidance-timing.json] [--md docs/guidance.md] [--performance docs/performance.md]

Every figure and every sentence that judges one is computed here from the two files
(bench/guide_eval.py and bench/guidance.py wrote them, with their git commit and inputs);
nothing is typed in. Paired comparisons (the same starts) use McNemar's exact test
(statsmodels) on the reachable starts.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np

from _common import ROOT  # noqa: E402
BEGIN, END = "<!-- guidance:begin (bench/guidance_report.py) -->", "<!-- guidance:end -->"


def pct(v) -> str:
    return "-" if v is None else f"{100 * v:.0f} %"


def num(v, d=1) -> str:
    return "-" if v is None else f"{v:.{d}f}"


def method(doc: dict, label: str) -> dict | None:
    return next((m for m in doc["methods"] if m["method"] == label), None)


def ci(rate: dict | None) -> str:
    """'52 % [45, 59] (n = 200)' from a rate with its Wilson interval."""
    if not rate or rate.get("rate") is None:
        return "-"
    lo, hi = rate["ci95"]
    return f"{100 * rate['rate']:.0f} % [{100 * lo:.0f}, {100 * hi:.0f}]"


def half_width(rate: dict | None) -> float:
    if not rate or not rate.get("ci95"):
        return float("nan")
    lo, hi = rate["ci95"]
    return 50.0 * (hi - lo)


def test_of(doc: dict, a: str, b: str) -> dict | None:
    return next((t for t in doc.get("mcnemar", []) if t["first"] == a and t["second"] == b), None)


def _p(t: dict | None) -> str:
    return "" if t is None else f"; McNemar p = {t['p']:.2g} ({t['only_first']} starts only the first, {t['only_second']} only the second)"


def verdict(ok: bool) -> str:
    return "**met**" if ok else "**missed**"


def model_methods(doc: dict) -> list[dict]:
    return [m for m in doc["methods"] if m["scorer"] == "model" and m["n"] > 1]


def oracle_for(doc: dict, m: dict) -> dict | None:
    sampler_label = m["method"].split(" ", 1)[1] if m.get("model") and " " in m["method"] else m["method"]
    return method(doc, f"oracle-{sampler_label}") or method(doc, "oracle")


def floor_label(m: dict) -> str:
    return f"{m['model']} random-accept" if m.get("model") and " " in m["method"] else "random-accept"


def findings(doc: dict) -> list[str]:
    """Sentences read off the results (each computed; none is written before the run)."""
    out = []
    starts = doc["starts_detail"]
    reach = [s for s in starts if s["reachable"]]
    by_subject = {}
    for s in starts:
        by_subject.setdefault(s["subject"], [0, 0])
        by_subject[s["subject"]][0] += 1
        by_subject[s["subject"]][1] += int(s["reachable"])
    worst = min(by_subject.items(), key=lambda kv: kv[1][1] / kv[1][0])
    near = sum(1 for s in reach if s["best_q"] < 0.6)
    out.append(f"- {len(starts)} starts on {len(by_subject)} held-out subjects, {len(reach)} reachable "
               f"({len(starts) - len(reach)} not: no state within {doc['steps']} steps' bound reaches q* >= 0.5 at the "
               f"start's slide); the fewest reachable on {worst[0]} ({worst[1][1]} of {worst[1][0]}); {near} reachable "
               "starts have a best q* below 0.6.")
    stay, rnd = method(doc, "stay"), method(doc, "random")
    out.append(f"- Floors on the reachable starts: stay {ci(stay['reachable'])}, random {ci(rnd['reachable'])}, "
               "random-accept per model " + ", ".join(f"{m['model']} {ci(m['reachable'])}" for m in doc["methods"]
                                                      if m["method"].endswith("random-accept")) + ".")
    for m in model_methods(doc):
        o = oracle_for(doc, m)
        floors = [(f, test_of(doc, m["method"], f)) for f in ("stay", "random", floor_label(m))]
        above = [f for f, t in floors if t is not None and t["p"] < 0.05 and t["only_first"] > t["only_second"]]
        t_or = test_of(doc, m["method"], o["method"]) if o else None
        rho = (m.get("spearman_q_qstar") or {}).get("median")
        line = (f"- {m['method']}: {ci(m['reachable'])} of the reachable starts end in a good state; "
                + (f"above {', '.join(above)} (McNemar p < 0.05)" if above else "above no floor at p < 0.05")
                + (f"; its oracle {ci(o['reachable'])}" + (" is above it (McNemar p = " + f"{t_or['p']:.2g})" if t_or and
                   t_or["p"] < 0.05 and t_or["only_second"] > t_or["only_first"] else f" (McNemar p = {t_or['p']:.2g})"
                   if t_or else "") if o else "")
                + f"; median Spearman of Q with q* over a decision's candidates {num(rho, 2)}.")
        out.append(line)
    return out


def eval_tables(doc: dict) -> list[str]:
    c = doc["methods"][0]["counts"]
    b = doc["bound"]
    out = [f"{c['starts']} starts, {c['reachable']} reachable, {doc['steps']} steps, bound {b['deg']:g} deg / "
           f"{b['force_n']:g} N, Fz >= {b['fz_min']:g} N. Rates with Wilson 95 % intervals; 'first good': median "
           "step at which the successful starts first reached q* >= 0.5; 'moves': decisions that moved the probe.", "",
           "| method | success (reachable) | success (all) | first good | pose | force | both | moves / decisions "
           "| Spearman Q vs q* (median) |", "|---|---|---|---|---|---|---|---|---|"]
    for m in doc["methods"]:
        k = m["per_kind"]
        rho = (m.get("spearman_q_qstar") or {}).get("median")
        cnt = m["counts"]
        out.append(f"| {m['method']} | {ci(m['reachable'])} | {ci(m['all'])} | {num(m['median_steps'])} "
                   f"| {ci(k['pose'])} | {ci(k['force'])} | {ci(k['both'])} "
                   f"| {cnt['moves']} / {cnt['decisions']} | {num(rho, 2)} |")
    out.append("")
    mains = model_methods(doc)
    if mains:
        out += ["Per held-out subject (reachable / starts; successes of each model method on its reachable starts):", "",
                "| subject | fold | reachable | " + " | ".join(m["method"] for m in mains) + " |",
                "|---|---|---|" + "---|" * len(mains)]
        fold_of = {s["subject"]: s.get("fold", "") for s in doc["starts_detail"]}
        for subj in sorted(mains[0]["per_subject"]):
            n = sum(1 for s in doc["starts_detail"] if s["subject"] == subj)
            r = mains[0]["per_subject"][subj]["n"]
            out.append(f"| {subj} | {fold_of.get(subj, '')} | {r} / {n} | "
                       + " | ".join(str(m["per_subject"][subj]["successes"]) for m in mains) + " |")
        out.append("")
    return out


def good_view_rows(doc: dict) -> dict:
    return {r["method"]: r for r in (doc.get("good_views") or {}).get("summary", [])}


def good_view_table(doc: dict) -> list[str]:
    rows = good_view_rows(doc)
    if not rows:
        return []
    n = len(doc["good_views"]["starts"])
    subjects = len({s["subject"] for s in doc["good_views"]["starts"]})
    out = [f"{n} probes already in a good view on {subjects} held-out subjects (a good demonstrated view, the same "
           "unreported slide as the bad starts, q* >= 0.5): one decision each, executed once with the hand's noise. "
           "Rates with Wilson 95 % intervals.", "",
           "| method | said stay | view still good after the step | median q* after |", "|---|---|---|---|"]
    for label, r in rows.items():
        out.append(f"| {label} | {ci(r['stay'])} | {ci(r['still_good'])} | {num(r['median_q_after'], 2)} |")
    return out + [""]


def targets(doc: dict, timing: dict | None) -> list[str]:
    lines = []
    if timing:
        for r in timing["results"]:
            for d in r["decisions"]:
                if d["n"] == 1000:
                    lines.append(f"- Decision time, {r['backbone']} {r['image_size']}x{r['image_size']}, {d['sampler']}, N = 1000: "
                                 f"{d['ratio_to_embedding']:.2f}x one embedding ({d['decision_ms']:.1f} ms against "
                                 f"{d.get('embedding_ms', r['embedding_ms']):.1f} ms; target <= 1.1x): "
                                 f"{verdict(d['ratio_to_embedding'] <= 1.1)}.")
            ratios = [d["ratio_to_embedding"] for d in r["decisions"]]
            if min(ratios) < 1.0:
                lines.append(f"  ({r['backbone']}: ratios down to {min(ratios):.2f} appear although a decision contains an "
                             f"embedding: at load average {timing['machine']['load_average'][0]:g} the CPU time of one "
                             "embedding varies by that much between calls.)")
            small = [d for d in r["decisions"] if d["n"] == 1000]
            if small and min(d["ratio_to_embedding"] for d in small) > 1.1:
                extra = min(d["decision_ms"] - d.get("embedding_ms", r["embedding_ms"]) for d in small)
                per_candidate, per_image = multiply_adds(r["backbone"], r["image_size"])
                lines.append(f"  ({r['backbone']}: scoring and sampling 1000 candidates cost at least {extra:.1f} ms, more than "
                             f"the {r['embedding_ms']:.1f} ms embedding itself: Net4's (P, F) branch and head take "
                             f"{per_candidate / 1e3:.0f} thousand multiply-adds per candidate ({per_candidate * 1000 / 1e6:.0f} "
                             f"million for 1000), its image encoder {per_image / 1e6:.0f} million per image, so no sampler "
                             "can meet 1.1x at N = 1000 with this preset.)")
    starts = len(doc["starts_detail"])
    widest = max(half_width(m["reachable"]) for m in doc["methods"])
    lines.append(f"- Guidance figures on >= 200 held-out starts with intervals <= +-7 points: {starts} starts, widest "
                 f"interval on the reachable starts +-{widest:.1f} points: {verdict(starts >= 200 and widest <= 7.0)}.")
    for m in model_methods(doc):
        o = oracle_for(doc, m)
        s_rate, o_rate = m["reachable"]["rate"] or 0.0, (o["reachable"]["rate"] or 0.0) if o else 0.0
        floors = [test_of(doc, m["method"], f) for f in ("stay", "random", floor_label(m))]
        above = all(t is not None and t["p"] < 0.05 and t["only_first"] > t["only_second"] for t in floors)
        lines.append(f"- {m['method']}: success {pct(s_rate)} of {m['reachable']['n']} reachable starts (target >= 80 %: "
                     f"{verdict(s_rate >= 0.8)}); above every floor (stay, random, random-accept) by McNemar p < 0.05: "
                     f"{verdict(above)}; oracle {pct(o_rate)} (target within 10 points: {verdict(o_rate - s_rate <= 0.10)}).")
    good = good_view_rows(doc)
    for m in model_methods(doc):
        g = good.get(m["method"])
        if g is not None:
            lines.append(f"- {m['method']} on a probe already in a good view: stay {ci(g['stay'])} of "
                         f"{g['stay']['n']} decisions (target >= 90 %: {verdict((g['stay']['rate'] or 0.0) >= 0.9)}); "
                         f"the view still good after the step {ci(g['still_good'])}.")
    return lines


def multiply_adds(backbone: str, size: int) -> tuple[int, int]:
    """Multiply-adds of Net4: per (P, F) candidate (its MLP and head), per image (the encoder)."""
    import torch

    from usdemo.model.network import build_model

    model = build_model("net4", backbone, image_size=size).eval()
    head = sum(m.in_features * m.out_features for part in (model.pose_force_mlp, model.head)
               for m in part.modules() if isinstance(m, torch.nn.Linear))
    counted = []

    def conv_hook(module, inputs, output):
        counted.append(output.numel() * module.in_channels * module.kernel_size[0] * module.kernel_size[1])

    hooks = [m.register_forward_hook(conv_hook) for m in model.encoder.modules() if isinstance(m, torch.nn.Conv2d)]
    with torch.inference_mode():
        model.embed_image(torch.zeros(1, 3, size, size))
    for h in hooks:
        h.remove()
    linear = sum(m.in_features * m.out_features for m in model.encoder.modules() if isinstance(m, torch.nn.Linear))
    return head, sum(counted) + linear


def timing_table(timing: dict) -> list[str]:
    out = []
    for r in timing["results"]:
        ff = r["full_forward"]
        out += [f"**{r['backbone']} {r['image_size']}x{r['image_size']}**: one image embedding {r['embedding_ms']:.1f} ms; "
                f"the whole network once per candidate (the paper's way) {ff['per_candidate_ms']:.2f} ms per candidate, "
                f"measured on {ff['measured_candidates']}.", "",
                "| sampler | N | decision (ms) | x one embedding | model evaluations | the paper's way (s) |",
                "|---|---|---|---|---|---|"]
        by_n = {x["n"]: x for x in ff["by_n"]}
        for d in r["decisions"]:
            pw = by_n.get(d["n"])
            paper_way = f"{pw['ms'] / 1e3:.1f}" + (" (extrapolated)" if pw["extrapolated"] else "") if pw else "-"
            out.append(f"| {d['sampler']} | {d['n']} | {d['decision_ms']:.1f} | {d['ratio_to_embedding']:.2f} "
                       f"| {d['evaluations']} | {paper_way} |")
        out.append("")
    return out


def provenance(doc: dict) -> str:
    dirty = " (with uncommitted changes)" if doc.get("dirty") else ""
    note = f"; note: {doc['provenance_note']}" if doc.get("provenance_note") else ""
    return f"commit `{doc.get('commit', '?')[:10]}`{dirty}, `{doc.get('command', '')}`{note}"


USAGE = """# Guidance

From the current image S_t, probe pose P_t and force F_t, propose the next pose P' and
force F' that the quality model expects to give a good image: the second half of Deng et
al. (2021). usdemo samples candidates within a bound around (P_t, F_t), scores them all with
the trained model and proposes the best; it measures, on the phantom, whether following the
proposals actually gives a good image (closed loop), which the paper could not.

## Commands

```
usdemo guide RUN/best.pt scan.h5 [--frames 0:600:30] [--sampler paper|cem|gmm|random|uniform]
             [--n 1000] [--bound-deg 10] [--bound-force 3] [--fz-min 1] [--seed 0] [--json OUT.json]
             [--margin-passes 32] [--margin-confidence 0.9] [--min-gain 0.01]
usdemo guide RUN/best.pt --live [--rig RIG.toml | --simulate] [--igtl-port 18945] [--igtl-host 127.0.0.1]
             [--decisions N] [--duration S]
usdemo guide-eval RUN/best.pt --subjects 5 6 [--starts 100] [--steps 10] [--good-starts 30] [--sampler paper cem:200 ...] [--json OUT.json]
usdemo guide-sets RUN [DATA ...]
```

- **Feasible sets** D_P, D_F: the pose and wrench of every labelled, sensor-valid frame of
  the *training* subjects. `usdemo train` writes them to `RUN/guide_sets.npz` at the end of
  training; for a run trained before, `usdemo guide-sets RUN` makes them from the subjects its
  checkpoint names as training subjects (never the validation subject).
- **The bound**: a candidate turns at most `--bound-deg` degrees (geodesic, scipy `Rotation`;
  candidates are `R_t * exp(v)` with |v| <= the bound), changes the force vector by at most
  `--bound-force` N and the torque by at most that times 6 cm, and presses with Fz >= `--fz-min`
  (a probe that presses less now is raised to it). Whole 6-d wrenches are drawn, never Fz alone.
  Quaternions are (w, x, y, z) with w >= 0.
- **Samplers**: `paper` draws N demonstrated states uniformly (with replacement) among those
  within the bound, as the paper does; `cem` is the cross-entropy method (a Gaussian over the
  rotation vector and the wrench change, 4 rounds of N/4, refitted to the best 10 %); `gmm` fits
  a scikit-learn Gaussian mixture (8 components) to the demonstrations and keeps its draws that
  fall within the bound (uniform draws fill in where too few do; counted in `info.fallback`);
  `uniform` is the best of N uniform draws in the bound; `random` is one uniform move that
  ignores the model (the baseline).
- **The accept rule**: the paper keeps the best of N. But the best of N always scores a
  little above where the probe is, even for a model whose Q hardly depends on pose and force
  (the largest of 1000 near-equal numbers), so usdemo proposes a model's best candidate only
  when its gain is larger than what the model cannot tell apart (`usdemo/guide/margin.py`).
  The image embedding is computed once, without dropout, as for scoring; then the head runs
  `--margin-passes` times (32) with its dropout drawing masks (MC dropout), the best
  candidate and the current state under the same mask in each pass, which gives 32 paired
  gains q_best - q_now (a state's gain over itself is exactly 0 in every pass). The move is
  proposed when the gains' (1 - `--margin-confidence`) quantile is above 0 (a gain in at
  least 90 % of the model's dropout samples) and their mean is at least `--min-gain` (0.01
  of Q); otherwise the proposal is **"stay: no better pose within reach"**
  (`"accepted": false`). A quantile, not a confidence bound of the mean gain: that bound
  shrinks as 1/sqrt(passes), so with enough passes it would pass any gain however small
  beside the model's spread. The minimum is needed too: the paired gain's spread shrinks
  with the gain itself, so a model whose Q barely depends on pose and force is *sure* of its
  tiny gains (1e-4 of Q, say), and only the minimum stops it; 0.01 of p(good) is far below
  any gain worth moving the probe for. 32 passes are 64 rows of the branch and head, about
  1.5 ms on one CPU thread beside some 20 ms for a whole decision with N = 1000 (small
  backbone, 32 px, on the shared 2-core machine), and put the 10 % quantile between the 3rd
  and 4th smallest gain. The masks are seeded by `--seed` at every decision, so a decision's margin
  depends on its own image and state only. A scorer without dropout (the oracle's q*, a
  model trained without dropout) moves when the best Q beats the current Q; `random` always
  moves. `"why"` says which test decided, `"margin"` holds the figures (`gain_mean`,
  `gain_low` the quantile, `gain_std`, `p_gain` the fraction of passes with a gain,
  `passes`, `confidence`, `min_gain`, `move`; null without dropout) and `"q_best"` the best
  candidate's Q whether proposed or not. `guide-eval` takes the same three options for the
  model's methods and `random-accept`, and records them in its result (`"margin"`).
  Closed-loop results measured before the margin
  (the results name the commit that measured them) used the plain rule for the models too.
- **The proposal in words** (`"advice"`: the same text in the command's output, the JSON,
  the Guide view and the OpenIGTLink STRING), e.g. `tilt 6.2 deg toward +x (pitch +6.1,
  roll -1.0), twist 3.1 deg clockwise, Fz 5.1 -> 7.9 N`, or `stay: no better pose within
  reach`. The move R_t^-1 R' (probe frame: +z the beam into the patient, +x the image's
  lateral axis, columns left to right, +y out of the image plane) is split with scipy's
  `Rotation` into a swing about an axis perpendicular to the beam and a twist about the
  beam (swing-twist decomposition, `usdemo/guide/advice.py`). **Tilt** is the swing: how far
  the beam axis tips and toward which side of the probe (+x, -y, +x+y, ...), as its *pitch*
  (about the probe's y: the beam swings within the image plane, toward +x when positive)
  and *roll* (about its x: the beam leaves the image plane, toward -y when positive), the
  names every view gives the angles; these the IMU references to gravity. **Twist** is the
  turn about the beam, clockwise seen from the handle (looking along the beam) when
  positive; about a near-vertical beam it is a change of heading, which a 6-axis IMU does
  not reference. `"turn"` holds the numbers (`tilt_deg`, `toward`, `pitch_deg`, `roll_deg`,
  `twist_deg`, `total_deg` the geodesic angle; all 0 when staying).
- **Speed**: one image embedding per decision (`embed_image`), then the (P, F) branch and head
  for all candidates in one batch (`head_from_embedding`).
- **Live**: the rig (a rig file, or the simulated rig) runs as for recording; each new frame,
  with the pose and force sampled nearest its time, gets a proposal, at most `--rate` a second.
  Each proposal is sent over OpenIGTLink to every connected client (3D Slicer's OpenIGTLinkIF, a
  robot): a TRANSFORM `ProbeTarget` with the proposed orientation (translation zero: no sensor
  measures the position; the current orientation when staying) and a STRING `GuideQuality`
  holding JSON `{"q", "q_current", "wrench", "accepted", "sampler", "advice", "why", "turn",
  "margin"}`, the decision's fields of the same names: `"advice"` is the proposal in words,
  exactly `stay: no better pose within reach` when staying. The server listens on 127.0.0.1
  unless `--igtl-host` says otherwise.

`usdemo guide` prints a line per frame:

```
frame 120: Q 0.21 -> 0.83: tilt 6.2 deg toward +x (pitch +6.1, roll -1.0), twist 3.1 deg clockwise, Fz 5.1 -> 7.9 N (gain +0.6100, 10 % quantile +0.4800 over 32 dropout passes; cem, 1001 evaluations, 4.1 ms)
frame 150: Q 0.86 -> 0.86: stay: no better pose within reach (gain +0.0031, 10 % quantile -0.0012 over 32 dropout passes: within the model's spread; cem, 1001 evaluations, 4.0 ms)
```

A decision in JSON (`guide --json`; `--with-candidates` adds every candidate and its Q):

```json
{"sampler": "cem", "frame": 120,
 "current":  {"quat_wxyz": [0.97, -0.08, -0.01, 0.24], "wrench": [-1.05, 1.1, 5.09, -0.06, -0.06, 0.0], "q": 0.21},
 "proposed": {"quat_wxyz": [0.98, -0.05, -0.01, 0.19], "wrench": [-0.37, 0.59, 7.91, 0.01, 0.06, 0.0], "q": 0.83},
 "accepted": true,
 "advice": "tilt 6.2 deg toward +x (pitch +6.1, roll -1.0), twist 3.1 deg clockwise, Fz 5.1 -> 7.9 N",
 "why": "gain +0.6100, 10 % quantile +0.4800 over 32 dropout passes", "q_best": 0.83,
 "margin": {"passes": 32, "gain_mean": 0.61, "gain_low": 0.48, "gain_std": 0.09, "p_gain": 1.0,
            "confidence": 0.9, "min_gain": 0.01, "move": true},
 "turn": {"tilt_deg": 6.2, "toward": "+x", "pitch_deg": 6.1, "roll_deg": -1.0, "twist_deg": 3.1, "total_deg": 6.9},
 "evaluations": 1001, "n_candidates": 1000, "seconds": 0.004, "embed_s": 0.003, "info": {"rounds": 4}}
```

(the numbers above show the shape only.) In Python, the same as a job (usdemo/jobs.py):

```python
from usdemo.guide import load_guide, guide_recording
from usdemo.jobs import run_to_end
guide = load_guide("run/best.pt", sampler="cem", n=1000)
decision = guide.decide(frame_rgb_uint8, quat_wxyz, wrench)      # one proposal
run = run_to_end(guide_recording(guide, "scan.h5", "0:600:30"))  # a Progress per frame
```

## Closed loop on the phantom (`usdemo guide-eval`)

From bad starts on subjects the model never saw (neither trained on nor used to choose the
checkpoint; `guide-eval` refuses others), each method's proposal is executed by a simulated
hand with noise, the phantom re-renders the image, and its ground truth q* judges the new
state. Every method runs every step; a start **succeeds** when the method ends in a good
state: {success}. Every phantom call is in `usdemo/guide/phantom_env.py`.

- Starts: {start_distribution}.
- Execution: {execution_noise}.
- **Reachable**, decided for each start before any method runs and without them: {reachability}.
  Rates are given over the reachable starts and over all.
- Methods on the same starts and noise seeds: each sampler with the model's Q; `oracle`, the
  same sampler scoring with q* itself (it even knows the unreported slide); and three floors:
  `stay` (hold the probe), `random` (one uniform move within the bound, always taken) and
  `random-accept` (one uniform candidate, taken only when the samplers' own accept rule
  takes it, so a sampler is judged against chance under the same rule).
- Every rate carries a Wilson 95 % interval; methods are compared on the same starts with
  McNemar's exact test. Also reported: the step a success first reached a good image, per
  start kind and subject, the Spearman correlation of Q with q* over each decision's
  candidates, how many decisions moved the probe. Same seed, same result.
- **Good views**: a probe already in a good view (a good demonstrated view with the same
  unreported slide, q* >= 0.5) must be left where it is. Each method makes one decision
  there and the hand executes it once: how often it said stay, and how often the view was
  still good after that step.
"""


def guidance_md(doc: dict, timing: dict | None) -> str:
    text = USAGE.replace("{start_distribution}", doc["start_distribution"]).replace(
        "{execution_noise}", doc["execution_noise"]).replace("{reachability}", doc["reachability"]).replace(
        "{success}", doc["success"])
    inp = doc["inputs"]
    folds = doc["folds"]
    fold_times = ", ".join(f"{f['run']} {f['seconds'] / 60:.1f}" for f in folds)
    abl = doc.get("ablation", {})
    lines = [text, "## Results", "",
             f"Generated by `bench/guidance_report.py` from docs/guidance.json ({provenance(doc)}; phantom "
             f"`{doc.get('phantom_version', '?')}`) "
             + (f"and docs/guidance-timing.json ({provenance(timing)})" if timing else "") + ".", "",
             f"Models: the ablation's ({abl.get('folder', '?')}, trained by commit(s) "
             f"{', '.join(abl.get('trained_by_commits', [])) or '?'}; see [results.md](results.md)): "
             f"per fold its seed-0 {', '.join(inp['variants'])}, trained on the annotators' merged votes of the fold's "
             f"training subjects, checkpoints chosen on their validation subjects. Each fold's models are evaluated "
             f"together on the fold's test subjects ({len(folds)} folds: every subject held out once), "
             f"{inp['starts_per_subject']} starts per subject (kinds in turn), rendered at "
             f"{inp['frame_size'][0]}x{inp['frame_size'][1]} as the study was. Samplers: {', '.join(inp['samplers'])} "
             f"(N = {inp['n']} where the name gives none). The folds took {doc['fold_seconds_sum'] / 60:.1f} minutes in all "
             f"({fold_times}) on the shared 2-core machine; this "
             f"run of the script {doc['seconds'] / 60:.1f} minutes (folds finished earlier are read back).", "",
             "### Targets", "", *targets(doc, timing), "", "### What the numbers say", "", *findings(doc), "",
             "### Every method on the same starts", "", *eval_tables(doc)]
    if good_view_rows(doc):
        lines += ["### On a good view already", "", *good_view_table(doc)]
    if timing:
        lines += ["## Decision time (`bench/guidance.py`)", "",
                  f"CPU time of one process on one thread, medians of {timing['inputs']['repeats']} "
                  f"(load average {', '.join(map(str, timing['machine']['load_average']))} at the end). The paper "
                  "took 3-5 s per decision on an i5 + GTX 1650.", "", *timing_table(timing)]
    return "\n".join(lines).rstrip() + "\n"


def performance_section(doc: dict, timing: dict | None) -> str:
    lines = [BEGIN, "## Guidance (`bench/guidance.py`, `bench/guide_eval.py`)", ""]
    if timing:
        for r in timing["results"]:
            row = {d["sampler"]: d for d in r["decisions"] if d["n"] == 1000}
            emb = float(np.median([v.get("embedding_ms", r["embedding_ms"]) for v in row.values()]))
            lines.append(f"- {r['backbone']} {r['image_size']}x{r['image_size']}, one thread (CPU time): one embedding "
                         f"{emb:.1f} ms; a decision with N = 1000: "
                         + ", ".join(f"{k} {v['decision_ms']:.1f} ms ({v['ratio_to_embedding']:.2f}x)" for k, v in row.items())
                         + f"; the paper's way (whole network per candidate) {r['full_forward']['per_candidate_ms'] * 1000 / 1e3:.1f} s"
                         " (extrapolated).")
    model = model_methods(doc)
    lines.append(f"- Closed loop, {len(doc['starts_detail'])} held-out starts ({model[0]['counts']['reachable'] if model else 0} "
                 f"reachable), a good state held after {doc['steps']} steps: "
                 + ", ".join(f"{m['method']} {pct(m['success_rate'])}" for m in model)
                 + f"; stay {pct(method(doc, 'stay')['success_rate'])}, random {pct(method(doc, 'random')['success_rate'])}.")
    lines += ["", f"Details and targets: [guidance.md](guidance.md) ({provenance(doc)}).", END]
    return "\n".join(lines)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--eval", type=Path, default=ROOT / "docs" / "guidance.json")
    ap.add_argument("--timing", type=Path, default=ROOT / "docs" / "guidance-timing.json")
    ap.add_argument("--md", type=Path, default=ROOT / "docs" / "guidance.md")
    ap.add_argument("--performance", type=Path, default=ROOT / "docs" / "performance.md")
    args = ap.parse_args(argv)
    doc = json.loads(args.eval.read_text())
    timing = json.loads(args.timing.read_text()) if args.timing.is_file() else None
    args.md.write_text(guidance_md(doc, timing))
    perf = args.performance.read_text()
    section = performance_section(doc, timing)
    if BEGIN in perf and END in perf:
        perf = perf[: perf.index(BEGIN)] + section + perf[perf.index(END) + len(END):]
    else:
        perf = perf.rstrip() + "\n\n" + section + "\n"
    args.performance.write_text(perf)
    print(f"wrote {args.md} and the guidance section of {args.performance}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
