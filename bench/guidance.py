"""Guidance decision time: each sampler at N = 100, 1000, 10000 candidates, one CPU thread.

    nice -n 10 .venv/bin/python bench/guidance.py [--json docs/guidance-timing.json]
        [--backbones vgg16 small] [--samplers paper cem gmm uniform] [--n 100 1000 10000]
        [--repeats 5] [--threads 1]

For VGG-16 at 224x224 and the small preset at 64x64 (weights untrained: time does not
depend on them) it measures, on one phantom frame and the phantom sonographer's
demonstrations as the feasible set:

- one image embedding (``embed_image``) alone;
- a whole decision (embedding, sampling, every candidate scored in one batch by
  ``head_from_embedding``) per sampler and N, and its ratio to one embedding (measured in
  alternation with an embedding alone, the median of the per-pair ratios);
- the paper's way, the whole network once per candidate: measured for a few
  candidates and extrapolated to N (labelled ``extrapolated`` in the JSON and tables).

Times are CPU time of this process (one thread), medians over --repeats; wall-clock
medians are kept beside them. Prints a table; --json writes the figures with the git commit
and every input. ``bench/guidance_report.py`` puts them into the docs.
"""

from __future__ import annotations

import argparse
import json
import platform
import sys
import time
from pathlib import Path

import numpy as np
import torch

from _common import ROOT, git_commit
from usdemo import __version__
from usdemo.guide import Bound, FeasibleSet, FullForwardScorer, Guide, ModelScorer, make_sampler
from usdemo.guide.phantom_env import PhantomEnv
from usdemo.guide.scoring import image_tensor
from usdemo.model.network import BACKBONES, build_model


def _cpu(fn) -> float:
    t0 = time.process_time()
    fn()
    return time.process_time() - t0


def _embed(model, x):
    with torch.inference_mode():
        return model.embed_image(x)


def _median_time(fn, repeats: int) -> float:
    """Median CPU seconds of one call (process time, one thread): on a machine shared with
    other jobs, wall-clock time also counts the time other processes held the core."""
    fn()  # warm-up: first calls allocate
    times, walls = [], []
    for _ in range(repeats):
        t0, w0 = time.process_time(), time.perf_counter()
        fn()
        times.append(time.process_time() - t0)
        walls.append(time.perf_counter() - w0)
    _median_time.last_wall = float(np.median(walls))
    return float(np.median(times))


def measure(backbone: str, samplers, ns, repeats: int, full_forward_k: int, env: PhantomEnv) -> dict:
    size = BACKBONES[backbone].image_size
    torch.manual_seed(0)
    model = build_model("net4", backbone, image_size=size).eval()
    quats, wrenches, q = env.demonstrated()
    feasible = FeasibleSet(quats, wrenches, (q >= 0.5).astype(np.int8), (env.pseudonym,))
    i = int(np.argmax(q))
    current = quats[i], wrenches[i]
    state = env.start("pose", np.random.default_rng(0))
    image = env.render(state)
    x = image_tensor(image, size)
    with torch.inference_mode():
        embed_s = _median_time(lambda: model.embed_image(x), repeats)
    rows = []
    for name in samplers:
        sampler = make_sampler(name, feasible, seed=0)
        for n in ns:
            guide = Guide(ModelScorer(model, size), sampler, Bound(), n=n, seed=0)
            # embedding and decision alternate, so both see the same load; the ratio is per pair
            pairs = [(_cpu(lambda: _embed(model, x)), _cpu(lambda: guide.decide(image, *current))) for _ in range(repeats + 1)][1:]
            e, dsec = np.array(pairs).T
            seconds, ratio = float(np.median(dsec)), float(np.median(dsec / e))
            d = guide.decide(image, *current)
            rows.append({"sampler": name, "n": n, "decision_ms": seconds * 1e3, "embedding_ms": float(np.median(e)) * 1e3,
                         "ratio_to_embedding": ratio, "evaluations": d.evaluations, "candidates": len(d.candidates.q),
                         "info": d.candidates.info})
            print(f"{backbone:>6} {name:>8} N={n:>6}: {seconds * 1e3:9.2f} ms = {ratio:5.2f} x one embedding", flush=True)
    full = FullForwardScorer(model, size)
    full.begin(image)
    cq = np.repeat(np.asarray(current[0])[None], full_forward_k, 0)
    cw = np.repeat(np.asarray(current[1])[None], full_forward_k, 0)
    per_candidate = _median_time(lambda: full.score(cq, cw), max(2, repeats // 2)) / full_forward_k
    paper_way = [{"n": n, "ms": per_candidate * n * 1e3, "extrapolated": n > full_forward_k} for n in ns]
    print(f"{backbone:>6} whole network per candidate: {per_candidate * 1e3:.2f} ms measured on {full_forward_k}, "
          + ", ".join(f"N={r['n']}: {r['ms'] / 1e3:.1f} s" + (" (extrapolated)" if r["extrapolated"] else "") for r in paper_way),
          flush=True)
    return {"backbone": backbone, "image_size": size, "embedding_ms": embed_s * 1e3, "decisions": rows,
            "full_forward": {"per_candidate_ms": per_candidate * 1e3, "measured_candidates": full_forward_k,
                             "by_n": paper_way}}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--json", type=Path, default=ROOT / "docs" / "guidance-timing.json")
    ap.add_argument("--backbones", nargs="+", default=["vgg16", "small"], choices=sorted(BACKBONES))
    ap.add_argument("--samplers", nargs="+", default=["paper", "cem", "gmm", "uniform"])
    ap.add_argument("--n", type=int, nargs="+", default=[100, 1000, 10000])
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--full-forward", type=int, default=0, help="candidates measured the paper's way (default 5 for VGG-16, 50 small)")
    ap.add_argument("--threads", type=int, default=1)
    args = ap.parse_args(argv)
    torch.set_num_threads(args.threads)
    commit = git_commit(("usdemo", "bench"))  # the code that runs: taken before anything else
    env = PhantomEnv(1, seed=0, frame_size=(240, 320), demo_seconds=60.0)
    results = []
    for backbone in args.backbones:
        k = args.full_forward or (5 if backbone.startswith("vgg") else 50)
        results.append(measure(backbone, args.samplers, args.n, args.repeats, k, env))
    out = {"format": "usdemo.bench.guidance-timing", **commit, "software_version": __version__,
           "command": "bench/guidance.py " + " ".join(argv if argv is not None else sys.argv[1:]),
           "inputs": {k: (str(v) if isinstance(v, Path) else v) for k, v in vars(args).items() if k != "json"},
           "machine": {"python": platform.python_version(), "torch": torch.__version__, "threads": args.threads,
                       "processor": platform.processor() or platform.machine(),
                       "load_average": list(np.round(__import__("os").getloadavg(), 2))},
           "feasible_set": "the phantom sonographer's 60 s demonstration of SIM-01 at 10 Hz",
           "results": results}
    args.json.parent.mkdir(parents=True, exist_ok=True)
    args.json.write_text(json.dumps(out, indent=1))
    print(f"wrote {args.json}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
