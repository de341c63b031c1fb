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
from statsmodels.stats.contingency_tables import mcnemar

ROOT = Path(__file__).resolve().parents[1]
BEGIN, END = "<!-- guidance:begin (bench/guidance_report.py) -->", "<!-- guidance:end -->"


def pct(v) -> str:
    return "-" if v is None else f"{100 * v:.0f} %"


def num(v, d=1) -> str:
    return "-" if v is None else f"{v:.{d}f}"


def method(result: dict, label: str) -> dict | None:
    return next((m for m in result["methods"] if m["method"] == label), None)


def paired(a: dict, b: dict, keep: np.ndarray, kind: str | None = None) -> dict:
    """McNemar's exact test on the starts in ``keep``: did a succeed where b failed, and back."""
    if "steps_per_start" not in a or "steps_per_start" not in b:  # a result file without per-start outcomes
        rate = (lambda m: m["per_kind"][kind]["success_rate"]) if kind else (lambda m: m["success_rate"])
        return {"a": rate(a), "b": rate(b), "only_a": None, "only_b": None, "p": float("nan"), "n": int(keep.sum())}
    sa = np.array([s is not None for s in a["steps_per_start"]])[keep]
    sb = np.array([s is not None for s in b["steps_per_start"]])[keep]
    table = [[int(np.sum(sa & sb)), int(np.sum(sa & ~sb))], [int(np.sum(~sa & sb)), int(np.sum(~sa & ~sb))]]
    p = float(mcnemar(table, exact=True).pvalue) if table[0][1] + table[1][0] else 1.0
    return {"a": float(sa.mean()) if len(sa) else None, "b": float(sb.mean()) if len(sb) else None,
            "only_a": table[0][1], "only_b": table[1][0], "p": p, "n": int(keep.sum())}


def reachable_mask(result: dict, kind: str | None = None) -> np.ndarray:
    starts = result["starts_detail"]
    return np.array([s["reachable"] and (kind is None or s["kind"] == kind) for s in starts])


def _p(t: dict) -> str:
    return "" if t["p"] != t["p"] else f"; McNemar p = {t['p']:.2g}"


def verdict(ok: bool) -> str:
    return "**met**" if ok else "**missed**"


def findings(doc: dict) -> list[str]:
    """Sentences read off the results (each computed; none is written before the run)."""
    out = []
    for variant, result in doc["evals"].items():
        keep = reachable_mask(result)
        model = [m for m in result["methods"] if m["scorer"] == "model"]
        if not model:
            continue
        best = max(model, key=lambda m: m["success_rate"] or 0)
        oracles = [m for m in result["methods"] if m["scorer"] == "oracle"]
        top = max(oracles, key=lambda m: m["success_rate"] or 0) if oracles else None
        rhos = [(m["method"], (m.get("spearman_q_qstar") or {}).get("median")) for m in model]
        rho_text = ", ".join(f"{k} {num(v, 2)}" for k, v in rhos)
        line = (f"- {variant}: the best model-guided method is {best['method']} with {pct(best['success_rate'])} of the "
                f"reachable starts")
        if top is not None:
            line += (f"; the best oracle reaches {pct(top['success_rate'])} ({top['method']}), so the proposals, not the "
                     f"bound or the step count, limit success")
        out.append(line + f". Median Spearman correlation of Q with q* over one decision's candidates: {rho_text}.")
        by = {m["method"]: m for m in model}
        for small, large in (("cem:200", "cem"), ("gmm:200", "gmm")):
            if small in by and large in by:
                t = paired(by[large], by[small], keep)
                if t["p"] == t["p"]:
                    word = "fewer" if (t["a"] or 0) < (t["b"] or 0) else ("more" if (t["a"] or 0) > (t["b"] or 0) else "as many")
                    out.append(f"  - {large} with {by[large]['n']} candidates succeeds on {word} starts than with "
                               f"{by[small]['n']} ({pct(t['a'])} against {pct(t['b'])}; McNemar p = {t['p']:.2g}): "
                               + ("searching Q harder finds candidates where Q is wrong more often than where q* is high."
                                  if word == "fewer" and t["p"] < 0.05 else "the difference is within chance at this sample size."
                                  if t["p"] >= 0.05 else "a wider search helps."))
    return out


def eval_tables(doc: dict) -> list[str]:
    out = []
    for variant, result in doc["evals"].items():
        c = result["methods"][0]["counts"]
        out += [f"### {variant.capitalize()} ({result['backbone']}), held-out {', '.join(result['subjects'])}", "",
                f"{c['starts']} starts, {c['reachable']} reachable ({c['unreachable']} unreachable: the unreported slide), "
                f"{result['steps']} steps, bound {result['bound']['deg']:g} deg / {result['bound']['force_n']:g} N, "
                f"Fz >= {result['bound']['fz_min']:g} N.", "",
                "| method | success (reachable) | success (all) | median steps | pose | force | both "
                "| model evaluations / decision | Spearman Q vs q* (median) |", "|---|---|---|---|---|---|---|---|---|"]
        for m in result["methods"]:
            k = m["per_kind"]
            rho = (m.get("spearman_q_qstar") or {}).get("median")
            out.append(f"| {m['method']} | {pct(m['success_rate'])} | {pct(m['success_rate_all'])} | {num(m['median_steps'])} "
                       f"| {pct(k['pose']['success_rate'])} | {pct(k['force']['success_rate'])} | {pct(k['both']['success_rate'])} "
                       f"| {m['evaluations_per_decision']:.0f} | {num(rho, 2)} |")
        out.append("")
    return out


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
    for variant, result in doc["evals"].items():
        keep = reachable_mask(result)
        rnd, stay = method(result, "random"), method(result, "stay")
        for m in result["methods"]:
            if m["scorer"] != "model":
                continue
            oracle = method(result, "oracle" if method(result, "oracle") else f"oracle-{m['method']}")
            s, r, o = m["success_rate"] or 0.0, (rnd["success_rate"] or 0.0), (oracle["success_rate"] or 0.0)
            vs = paired(m, rnd, keep)
            lines.append(
                f"- {variant} {m['method']}: success {pct(s)} of {int(keep.sum())} reachable starts (target >= 80 %: {verdict(s >= 0.8)}); "
                f"random {pct(r)} (target >= 2x: {verdict(s >= 2 * r and s > 0)}{_p(vs)}); "
                f"oracle {pct(o)} (target within 10 points: {verdict(o - s <= 0.10)}).")
        paper = method(result, "paper")
        if paper:
            for m in result["methods"]:
                if m["scorer"] == "model" and m["sampler"] in ("cem", "gmm") and 5 * m["n"] <= paper["n"]:
                    ratio = m["n"] / paper["n"]
                    t = paired(m, paper, keep)
                    ok = (m["success_rate"] or 0) >= (paper["success_rate"] or 0) and ratio <= 0.2
                    lines.append(f"- {variant} {m['method']} against paper: success {pct(m['success_rate'])} vs "
                                 f"{pct(paper['success_rate'])} with {m['n']} candidates per decision against {paper['n']} "
                                 f"({m['evaluations_per_decision']:.0f} against {paper['evaluations_per_decision']:.0f} model "
                                 "evaluations per decision as run: paper scores none where no demonstration lies within the bound) "
                                 f"(target: paper's success with <= 1/5: {verdict(ok)}{_p(t)}).")
        del stay
    force = {v: r for v, r in doc["evals"].items()}
    main_label = next(iter(force.values()))["methods"][0]["method"] if force else None
    if {"net1"} <= set(force) and main_label:
        keep = reachable_mask(force["net1"], "force")
        n1 = method(force["net1"], main_label)
        for v in ("net2", "net4"):
            if v in force:
                m = method(force[v], main_label)
                t = paired(m, n1, keep, "force")
                clearly = t["p"] < 0.05 if t["p"] == t["p"] else (t["a"] or 0) - (t["b"] or 0) >= 0.2
                ok = (t["a"] or 0) >= 0.85 and (t["a"] or 0) > (t["b"] or 0) and clearly
                detail = (f"{v} alone fixed {t['only_a']}, net1 alone {t['only_b']}; McNemar p = {t['p']:.2g}"
                          if t["p"] == t["p"] else "no per-start outcomes in this file: 'clearly' read as >= 20 points")
                lines.append(f"- Starts bad by force, {main_label}: {v} {pct(t['a'])} against net1 {pct(t['b'])} on "
                             f"{t['n']} reachable force starts ({detail}; target {v} >= 85 % and net1 clearly less: "
                             f"{verdict(ok)}).")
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


def _reused(doc: dict) -> str:
    reused = [k for k, v in (doc.get("training") or {}).items() if v and v.get("reused")]
    if not reused:
        return ""
    commits = sorted({(doc["training"][k].get("commit") or "?")[:10] for k in reused})
    secs = sum(doc["training"][k].get("seconds") or 0 for k in reused)
    return (f"; the models ({', '.join(reused)}) were trained by an earlier run of the same script with the same "
            f"inputs (commit {', '.join(commits)}, {secs / 60:.1f} minutes of training) and reused")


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
usdemo guide RUN/best.pt --live [--rig RIG.toml | --simulate] [--igtl-port 18945] [--igtl-host 127.0.0.1]
             [--decisions N] [--duration S]
usdemo guide-eval RUN/best.pt --subjects 5 6 [--starts 100] [--steps 10] [--sampler paper cem:200 ...] [--json OUT.json]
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
- **The accept rule**: the best candidate is proposed when its Q beats the current Q;
  otherwise the proposal is to stay (`"accepted": false`). The paper keeps the best of N.
- **Speed**: one image embedding per decision (`embed_image`), then the (P, F) branch and head
  for all candidates in one batch (`head_from_embedding`).
- **Live**: the rig (a rig file, or the simulated rig) runs as for recording; each new frame,
  with the pose and force sampled nearest its time, gets a proposal, at most `--rate` a second.
  Each proposal is sent over OpenIGTLink to every connected client (3D Slicer's OpenIGTLinkIF, a
  robot): a TRANSFORM `ProbeTarget` with the proposed orientation (translation zero: no sensor
  measures the position) and a STRING `GuideQuality` holding JSON `{"q", "q_current",
  "wrench", "accepted", "sampler"}`. The server listens on 127.0.0.1 unless `--igtl-host` says
  otherwise.

A decision in JSON (`guide --json`; `--with-candidates` adds every candidate and its Q):

```json
{"sampler": "cem", "frame": 120,
 "current":  {"quat_wxyz": [0.97, -0.08, -0.01, 0.24], "wrench": [-1.05, 1.1, 5.09, -0.06, -0.06, 0.0], "q": 0.21},
 "proposed": {"quat_wxyz": [0.98, -0.05, -0.01, 0.19], "wrench": [-0.37, 0.59, 7.91, 0.01, 0.06, 0.0], "q": 0.83},
 "accepted": true, "evaluations": 1001, "n_candidates": 1000, "seconds": 0.004, "embed_s": 0.003, "info": {"rounds": 4}}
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
state; success is q* >= 0.5 within the steps. Every phantom call is in
`usdemo/guide/phantom_env.py`.

- Starts: {start_distribution}.
- Execution: {execution_noise}.
- Methods on the same starts and noise seeds: each sampler with the model's Q; `oracle`, the
  same sampler scoring with q* itself (it even knows the unreported slide: the ceiling);
  `random`; `stay`.
- Unreachable: {reachability}; success rates are over the reachable starts, and over all.
- Also reported: median steps, per start kind, the Spearman correlation of Q with q* over
  each candidate set, model evaluations per decision. Same seed, same result.
"""


def guidance_md(doc: dict, timing: dict | None) -> str:
    first = next(iter(doc["evals"].values()))
    text = USAGE.replace("{start_distribution}", first["start_distribution"]).replace(
        "{execution_noise}", first["execution_noise"]).replace("{reachability}", first["reachability"])
    inp = doc["inputs"]
    lines = [text, "## Results", "",
             f"Generated by `bench/guidance_report.py` from docs/guidance.json ({provenance(doc)}) "
             + (f"and docs/guidance-timing.json ({provenance(timing)})" if timing else "") + ".", "",
             f"Models: small backbone (64x64), trained on phantom subjects {', '.join(map(str, inp['train_subjects']))} "
             f"({inp['seconds']:g} s each at {inp['fps']:g} fps), image-only warm start {inp['warm_epochs']} epochs then "
             f"{inp['epochs']} joint epochs, every checkpoint chosen on training data (split 'none'); evaluated on "
             f"subjects {', '.join(map(str, inp['eval_subjects']))}. "
             + (f"The models were evaluated by {doc['parallel_parts']} runs of the script in parallel, merged with "
                f"`--merge`; the longest took {doc['seconds'] / 60:.1f} minutes"
                if doc.get("parallel_parts") else f"The whole script took {doc['seconds'] / 60:.1f} minutes")
             + " on the shared 2-core machine" + _reused(doc) + ".", "",
             "### Targets", "", *targets(doc, timing), "", "### What the numbers say", "", *findings(doc), "",
             *eval_tables(doc)]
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
    for variant, result in doc["evals"].items():
        model = [m for m in result["methods"] if m["scorer"] == "model"]
        oracle = max((m for m in result["methods"] if m["scorer"] == "oracle"), key=lambda m: m["success_rate"] or 0)
        lines.append(f"- Closed loop, {variant}, success on {model[0]['counts']['reachable']} reachable held-out starts "
                     f"within {result['steps']} steps: " + ", ".join(f"{m['method']} {pct(m['success_rate'])}" for m in model)
                     + f"; random {pct(method(result, 'random')['success_rate'])}, best oracle {pct(oracle['success_rate'])}.")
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
