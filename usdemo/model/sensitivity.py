"""How much a model's Q depends on pose and force: the figure that says whether it can rank moves.

Guidance scores candidates (P', F') for one image, so what it needs from the model is a
logit that changes when only (P, F) changes. The figure, for a set of frames:

- ``sensitivity``: the mean |logit(S, P', F') - logit(S, P, F)| over the frames and over
  moves drawn uniformly within the guidance bound around each frame's own (P, F): a
  rotation vector in the ball of ``deg`` (probe frame, P' = P * exp(v)), a force change
  in the ball of ``force_n``, a torque change in the ball of ``force_n * lever_m``, Fz at
  least ``fz_min``; the logit is the log-odds of good, ``logits[1] - logits[0]``;
- ``spread``: the standard deviation of logit(S, P, F) across the frames;
- ``ratio``: sensitivity / spread. Near zero, Q is a function of the image alone and
  every candidate of a decision scores the same.

The bound's numbers are those of ``usdemo.guide.geometry.Bound`` (a test keeps them
equal); usdemo.model cannot import usdemo.guide, which stands on it.
"""

from __future__ import annotations

import math

import numpy as np
import torch
from scipy.spatial.transform import Rotation

MOVE_DEG = 10.0  # Bound.deg
MOVE_FORCE_N = 3.0  # Bound.force_n
MOVE_LEVER_M = 0.06  # Bound.lever_m: torque bound = force bound * lever
MOVE_FZ_MIN_N = 1.0  # Bound.fz_min
MOVES_PER_FRAME = 32
FLAT_RATIO = 0.05
"""Below this sensitivity / spread, a model cannot rank moves: guidance refuses it."""


def _ball(rng: np.random.Generator, n: int, dim: int, radius: float) -> np.ndarray:
    direction = rng.standard_normal((n, dim))
    direction /= np.maximum(np.linalg.norm(direction, axis=1, keepdims=True), 1e-12)
    return direction * radius * rng.random((n, 1)) ** (1.0 / dim)


def moves_within_bound(quat_wxyz: np.ndarray, wrench: np.ndarray, moves: int, rng: np.random.Generator,
                       deg: float = MOVE_DEG, force_n: float = MOVE_FORCE_N, lever_m: float = MOVE_LEVER_M,
                       fz_min: float = MOVE_FZ_MIN_N) -> tuple[np.ndarray, np.ndarray]:
    """``moves`` states uniform in the bound around each of N states: (N*moves, 4) wxyz, (N*moves, W)."""
    quat_wxyz, wrench = np.asarray(quat_wxyz, np.float64), np.asarray(wrench, np.float64)
    n = len(quat_wxyz)
    rotvec = _ball(rng, n * moves, 3, math.radians(deg))
    base = Rotation.from_quat(np.repeat(quat_wxyz, moves, axis=0), scalar_first=True)
    quats = (base * Rotation.from_rotvec(rotvec)).as_quat(scalar_first=True)
    quats[quats[:, 0] < 0] *= -1.0
    wrenches = np.repeat(wrench, moves, axis=0)
    wrenches[:, :3] += _ball(rng, n * moves, 3, force_n)
    wrenches[:, 3:6] += _ball(rng, n * moves, 3, force_n * lever_m)
    wrenches[:, 2] = np.maximum(wrenches[:, 2], fz_min)
    return quats, wrenches


def _log_odds(logits: torch.Tensor) -> torch.Tensor:
    return (logits[:, 1] - logits[:, 0]).double()


@torch.no_grad()
def pose_force_sensitivity(model, images, quat_wxyz, wrench, moves: int = MOVES_PER_FRAME, seed: int = 0,
                           batch: int = 64, deg: float = MOVE_DEG, force_n: float = MOVE_FORCE_N) -> dict:
    """The figure (module docstring) of a QualityNet on N frames.

    ``images``: (N, 3, H, W) float in [0, 1] at the model's input size (a tensor, or a
    callable ``rows -> tensor`` for frames read a batch at a time); ``quat_wxyz`` (N, 4)
    and ``wrench`` (N, W) as measured. The moves are drawn from ``seed`` alone.
    """
    model = model.eval()
    quat_wxyz, wrench = np.asarray(quat_wxyz, np.float64), np.asarray(wrench, np.float64)
    n = len(quat_wxyz)
    out = {"sensitivity": math.nan, "spread": math.nan, "ratio": math.nan, "frames": int(n), "moves": int(moves),
           "bound_deg": float(deg), "bound_force_n": float(force_n)}
    if n == 0 or not hasattr(model, "head_from_embedding"):
        return out
    rng = np.random.default_rng(seed)
    device = next(model.parameters()).device
    here, change = [], []
    for i in range(0, n, batch):
        rows = np.arange(i, min(n, i + batch))
        pixels = images(rows) if callable(images) else images[i:i + len(rows)]
        emb = model.embed_image(torch.as_tensor(pixels, dtype=torch.float32, device=device))
        p = torch.as_tensor(quat_wxyz[rows], dtype=torch.float32, device=device)
        f = torch.as_tensor(wrench[rows], dtype=torch.float32, device=device)
        now = _log_odds(model.head_from_embedding(emb, p, f))
        q2, f2 = moves_within_bound(quat_wxyz[rows], wrench[rows], moves, rng, deg, force_n)
        # a move model also takes the state the image was taken at (a paper model ignores it)
        moved = _log_odds(model.head_from_embedding(
            emb.repeat_interleave(moves, dim=0), torch.as_tensor(q2, dtype=torch.float32, device=device),
            torch.as_tensor(f2, dtype=torch.float32, device=device), p.repeat_interleave(moves, dim=0),
            f.repeat_interleave(moves, dim=0)))
        here.append(now.cpu())
        change.append((moved - now.repeat_interleave(moves)).abs().cpu())
    here_all, change_all = torch.cat(here).numpy(), torch.cat(change).numpy()
    s = float(change_all.mean())
    d = float(here_all.std()) if n > 1 else math.nan
    out.update(sensitivity=s, spread=d, ratio=s / d if d > 0 else math.nan)
    return out


def on_rows(model, prepared, rows, on: str, seed: int = 0, max_frames: int = 2000) -> dict:
    """The figure on ``rows`` of a PreparedData (usdemo.model.train), at most ``max_frames`` of
    them, evenly spaced so every recording keeps its share; ``on`` names them in the output."""
    rows = np.asarray(rows, dtype=np.int64)
    if len(rows) > max_frames:
        rows = rows[np.linspace(0, len(rows) - 1, max_frames).round().astype(np.int64)]
    dataset = prepared.dataset(rows)
    frames = prepared.frames
    figure = pose_force_sensitivity(model, lambda r: dataset.__getitems__(r)[0].float().div_(255.0),
                                    frames.pose[rows], frames.wrench[rows], seed=seed)
    figure["on"] = on
    return figure


def is_flat(figure: dict | None) -> bool | None:
    """True when a recorded figure says Q barely depends on (P, F); None when unknown."""
    if not figure:
        return None
    s, d = figure.get("sensitivity"), figure.get("spread")
    if s is None or d is None or not (math.isfinite(s) and math.isfinite(d)):
        return None
    return s < FLAT_RATIO * d


def describe(figure: dict | None) -> str:
    """One line for the CLI and the Model tab."""
    if not figure or figure.get("sensitivity") is None or not math.isfinite(figure.get("sensitivity", math.nan)):
        return "pose/force sensitivity: unknown"
    on = figure.get("on", "the frames")
    line = (f"pose/force sensitivity: moving (P, F) within {figure['bound_deg']:g} deg, {figure['bound_force_n']:g} N "
            f"changes the logit by {figure['sensitivity']:.3g} on average; its spread across {on} is "
            f"{figure['spread']:.3g} (ratio {figure['ratio']:.3g})")
    if is_flat(figure):
        line += f"; below {FLAT_RATIO:g} x spread: Q barely depends on pose and force, guidance will refuse it"
    return line
