"""Training throughput: the data pipeline alone vs the training step alone.

    .venv/bin/python bench/train.py [--quick] [--threads N] [--seconds S]

Writes a simulated 320x240 recording (the phantom), then for the CPU preset
(small, 64x64) and the paper's VGG-16 at 224x224 prints samples/s of

- the loader reading frames lazily from HDF5 (decompress, resize, batch), with 0 and 2
  DataLoader workers, and from the in-memory cache;
- the on-device augmentation of a batch;
- one SGD training step (forward, backward, update) on a batch already in memory;

and the ratio loader / step (goal: >= 3, so the loader never is the bottleneck).
Figures, not pass/fail; the machine's other load changes them.
"""

from __future__ import annotations

import argparse
import tempfile
import time
from pathlib import Path

import numpy as np
import torch

import _common  # noqa: F401  this checkout's usdemo first
from usdemo.model import TrainConfig, build_model, collect_frames
from usdemo.model.engine import make_loader
from usdemo.model.frames import FrameStore, QualityDataset, augment_batch, preload, to_unit_float
from usdemo.model.progress import run_to_end


def _simulate(path: Path, seconds: float) -> None:
    from usdemo.sim.record import SimulateConfig, simulate_recording

    for _ in simulate_recording(path, SimulateConfig(subject=1, seconds=seconds, seed=0, size=(320, 240))):
        pass


def loader_rate(frames, size: int, workers: int, cached: bool, batch: int, batches: int) -> float:
    store = FrameStore([s.path for s in frames.sources], size)
    cache = run_to_end(preload(frames, store)) if cached else None
    dataset = QualityDataset(frames, np.arange(len(frames)), store, cache)
    order = np.random.default_rng(0).permutation(len(frames)).tolist()
    loader = make_loader(dataset, batch, sampler=order, num_workers=workers)
    it = iter(loader)
    next(it)  # workers started, files opened
    n, start = 0, time.perf_counter()
    for k, b in enumerate(it):
        n += len(b[0])
        if k + 1 >= batches:
            break
    rate = n / (time.perf_counter() - start)
    del it, loader
    return rate


def augment_rate(size: int, batch: int, repeats: int) -> float:
    x = to_unit_float(torch.randint(0, 255, (batch, 3, size, size), dtype=torch.uint8))
    g = torch.Generator().manual_seed(0)
    augment_batch(x, g)
    start = time.perf_counter()
    for _ in range(repeats):
        augment_batch(x, g)
    return batch * repeats / (time.perf_counter() - start)


def step_rate(backbone: str, size: int, batch: int, steps: int) -> float:
    torch.manual_seed(0)
    model = build_model("net4", backbone, image_size=size).train()
    opt = torch.optim.SGD(model.parameters(), lr=1e-3, momentum=0.9)
    s, p, f = torch.rand(batch, 3, size, size), torch.randn(batch, 4), torch.randn(batch, 6)
    y = torch.randint(0, 2, (batch,))

    def step():
        loss = torch.nn.functional.cross_entropy(model(s, p, f), y)
        opt.zero_grad(set_to_none=True)
        loss.backward()
        opt.step()

    for _ in range(2):
        step()
    start = time.perf_counter()
    for _ in range(steps):
        step()
    return batch * steps / (time.perf_counter() - start)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="fewer repetitions")
    ap.add_argument("--threads", type=int, default=torch.get_num_threads(), help="torch CPU threads")
    ap.add_argument("--seconds", type=float, default=20.0, help="length of the simulated recording")
    args = ap.parse_args()
    torch.set_num_threads(args.threads)
    batch = TrainConfig().batch_size
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "bench.h5"
        _simulate(path, args.seconds)
        frames = collect_frames([str(path)])
        print(f"torch {torch.__version__}, {args.threads} thread(s); {len(frames)} labelled 320x240 frames; batch {batch}")
        print(f"{'preset':<16} {'loader w0':>10} {'loader w2':>10} {'cached':>10} {'augment':>10} {'train step':>11} {'w0/step':>8} {'w2/step':>8}")
        for backbone, size, steps in (("small", 64, 30), ("vgg16", 224, 3)):
            if args.quick:
                steps = max(2, steps // 3)
            batches = 6 if args.quick else 15
            w0 = loader_rate(frames, size, 0, False, batch, batches)
            w2 = loader_rate(frames, size, 2, False, batch, batches)
            cached = loader_rate(frames, size, 0, True, batch, batches)
            aug = augment_rate(size, batch, 10 if args.quick else 40)
            step = step_rate(backbone, size, batch, steps)
            print(f"{backbone + f' {size}x{size}':<16} {w0:>10.0f} {w2:>10.0f} {cached:>10.0f} {aug:>10.0f} {step:>11.1f} "
                  f"{w0 / step:>8.1f} {w2 / step:>8.1f}")
        print("samples/s; loader = read + decompress + resize + batch; step = forward + backward + SGD update")


if __name__ == "__main__":
    main()
