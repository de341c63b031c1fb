"""A grouped bar chart with error bars, drawn with OpenCV (no plotting library needed).

The ablation's figure: one group per network, one bar per series (training and
validation accuracy), mean +- std whiskers, optional reference marks (the paper's values).
"""

from __future__ import annotations

import math
from pathlib import Path

import cv2
import numpy as np

FONT = cv2.FONT_HERSHEY_SIMPLEX
SERIES_COLOURS = [(180, 119, 31), (14, 127, 255), (44, 160, 44), (40, 39, 214)]  # BGR (tab10 blue, orange, ...)
INK = (40, 40, 40)
GRID = (225, 225, 225)


def _text(img, text, org, scale=0.5, colour=INK, thickness=1, anchor="left"):
    (w, h), _ = cv2.getTextSize(text, FONT, scale, thickness)
    x, y = org
    if anchor == "center":
        x -= w // 2
    elif anchor == "right":
        x -= w
    cv2.putText(img, text, (int(x), int(y)), FONT, scale, colour, thickness, cv2.LINE_AA)
    return w, h


def _canvas(size, title: str, ylabel: str, y_range, tick_format: str = "{:.1f}", title_scale: float = 0.65):
    """A white image with the y grid, axes, title and vertical y label drawn: (img, ypix, (x0, x1, y0, y1))."""
    width, height = size
    img = np.full((height, width, 3), 255, np.uint8)
    left, right, top, bottom = 80, 30, 60, 90
    x0, x1, y0, y1 = left, width - right, height - bottom, top
    lo, hi = y_range

    def ypix(v: float) -> int:
        return int(round(y0 - (min(max(v, lo), hi) - lo) / (hi - lo) * (y0 - y1)))

    for k in range(11):
        v = lo + (hi - lo) * k / 10
        y = ypix(v)
        cv2.line(img, (x0, y), (x1, y), GRID, 1)
        _text(img, tick_format.format(v), (x0 - 8, y + 5), 0.45, anchor="right")
    cv2.line(img, (x0, y0), (x1, y0), INK, 1)
    cv2.line(img, (x0, y0), (x0, y1), INK, 1)
    if title:
        _text(img, title, (width // 2, 32), title_scale, thickness=2, anchor="center")
    # y label, vertical: drawn on its own canvas, then rotated into place
    (tw, th), _ = cv2.getTextSize(ylabel, FONT, 0.5, 1)
    label = np.full((th + 8, tw + 4, 3), 255, np.uint8)
    cv2.putText(label, ylabel, (2, th + 2), FONT, 0.5, INK, 1, cv2.LINE_AA)
    label = cv2.rotate(label, cv2.ROTATE_90_COUNTERCLOCKWISE)
    ly = (y0 + y1) // 2 - label.shape[0] // 2
    img[ly : ly + label.shape[0], 12 : 12 + label.shape[1]] = label
    return img, ypix, (x0, x1, y0, y1)


def _write(img, path) -> Path:
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    if not cv2.imwrite(str(path), img):
        raise OSError(f"could not write {path}")
    return path


def bar_chart(groups: list[str], series: dict[str, tuple[list[float], list[float]]], path: str | Path,
              title: str = "", ylabel: str = "accuracy", y_range: tuple[float, float] = (0.0, 1.0),
              references: dict[str, list[float | None]] | None = None, reference_label: str = "paper",
              size=(960, 540)) -> Path:
    """``series``: name -> (means, stds), one value per group; NaN draws no bar.
    ``references``: series name -> one value (or None) per group, drawn as a hollow
    diamond on that series' bar and named ``reference_label`` in the legend."""
    references = references or {}
    width, height = size
    img, ypix, (x0, x1, y0, y1) = _canvas(size, title, ylabel, y_range)

    names = list(series)
    n_groups, n_series = len(groups), max(1, len(names))
    slot = (x1 - x0) / max(1, n_groups)
    bar_w = slot * 0.7 / n_series
    for g, group in enumerate(groups):
        centre = x0 + slot * (g + 0.5)
        _text(img, group, (centre, y0 + 22), 0.5, anchor="center")
        for s, name in enumerate(names):
            means, stds = series[name]
            mean, std = means[g], stds[g]
            if mean is None or math.isnan(mean):
                continue
            bx = centre - slot * 0.35 + s * bar_w
            colour = SERIES_COLOURS[s % len(SERIES_COLOURS)]
            cv2.rectangle(img, (int(bx + 2), ypix(mean)), (int(bx + bar_w - 2), y0), colour, -1)
            mid = int(bx + bar_w / 2)
            if std and not math.isnan(std):
                top_y, bot_y = ypix(mean + std), ypix(mean - std)
                cv2.line(img, (mid, top_y), (mid, bot_y), INK, 1, cv2.LINE_AA)
                for y in (top_y, bot_y):
                    cv2.line(img, (mid - 5, y), (mid + 5, y), INK, 1, cv2.LINE_AA)
            if ypix(mean) < y0 - 24:  # the value at the bar's foot: clear of whiskers and reference marks
                _text(img, f"{mean:.3f}", (mid, y0 - 8), 0.4, colour=(255, 255, 255), anchor="center")
            ref = references.get(name, [None] * n_groups)[g]
            if ref is not None:
                ry = ypix(ref)
                pts = np.array([[mid, ry - 7], [mid + 7, ry], [mid, ry + 7], [mid - 7, ry]], np.int32)
                cv2.polylines(img, [pts], True, INK, 2, cv2.LINE_AA)
    # legend
    lx, ly = x0 + 10, height - 40
    for s, name in enumerate(names):
        colour = SERIES_COLOURS[s % len(SERIES_COLOURS)]
        cv2.rectangle(img, (lx, ly - 11), (lx + 18, ly + 3), colour, -1)
        w, _ = _text(img, name, (lx + 24, ly + 1), 0.5)
        lx += w + 50
    if any(v is not None for values in references.values() for v in values):
        pts = np.array([[lx + 9, ly - 12], [lx + 16, ly - 4], [lx + 9, ly + 4], [lx + 2, ly - 4]], np.int32)
        cv2.polylines(img, [pts], True, INK, 2, cv2.LINE_AA)
        _text(img, reference_label, (lx + 24, ly + 1), 0.5)
    return _write(img, path)


def box_chart(groups: list[str], values: list[list[float]], path: str | Path, title: str = "",
              ylabel: str = "balanced accuracy", y_range: tuple[float, float] = (0.0, 1.0),
              references: list[float | None] | None = None, reference_label: str = "paper",
              points_label: str = "one point per held-out subject", size=(960, 540)) -> Path:
    """One box per group (quartiles, median, whiskers to the furthest value within 1.5 IQR)
    over ``values[g]``, every value drawn as a point beside it; ``references`` (one value
    or None per group) as a hollow bar beside the box (the paper's figure)."""
    references = references or [None] * len(groups)
    width, height = size
    img, ypix, (x0, x1, y0, y1) = _canvas(size, title, ylabel, y_range, "{:.2f}", title_scale=0.6)
    slot = (x1 - x0) / max(1, len(groups))
    box_w = slot * 0.32
    rng = np.random.default_rng(0)  # fixed jitter: the same file for the same values
    colour = SERIES_COLOURS[0]
    for g, group in enumerate(groups):
        centre = x0 + slot * (g + 0.5)
        _text(img, group, (centre, y0 + 22), 0.5, anchor="center")
        v = np.array([x for x in values[g] if x is not None and np.isfinite(x)], dtype=np.float64)
        bx = centre - slot * 0.08
        if len(v):
            q1, med, q3 = np.percentile(v, [25, 50, 75])
            iqr = q3 - q1
            w_lo, w_hi = v[v >= q1 - 1.5 * iqr].min(), v[v <= q3 + 1.5 * iqr].max()
            left_x, right_x = int(bx - box_w / 2), int(bx + box_w / 2)
            cv2.rectangle(img, (left_x, ypix(q3)), (right_x, ypix(q1)), (235, 206, 170), -1)
            cv2.rectangle(img, (left_x, ypix(q3)), (right_x, ypix(q1)), colour, 2)
            cv2.line(img, (left_x, ypix(med)), (right_x, ypix(med)), INK, 2)
            for a, b in ((q3, w_hi), (q1, w_lo)):
                cv2.line(img, (int(bx), ypix(a)), (int(bx), ypix(b)), INK, 1, cv2.LINE_AA)
                cv2.line(img, (int(bx - box_w / 4), ypix(b)), (int(bx + box_w / 4), ypix(b)), INK, 1, cv2.LINE_AA)
            for x in v:
                px = int(bx - box_w / 2 - 10 + rng.uniform(-5, 5))
                cv2.circle(img, (px, ypix(x)), 3, SERIES_COLOURS[1], -1, cv2.LINE_AA)
            _text(img, f"median {med:.3f}", (bx, ypix(w_hi) - 10), 0.4, anchor="center")
        ref = references[g] if g < len(references) else None
        if ref is not None:
            rx = int(centre + slot * 0.22)
            cv2.rectangle(img, (rx - int(slot * 0.07), ypix(ref)), (rx + int(slot * 0.07), y0), INK, 2)
            _text(img, f"{ref:.3f}", (rx, ypix(ref) - 6), 0.4, anchor="center")
    lx, ly = x0 + 10, height - 40
    cv2.rectangle(img, (lx, ly - 11), (lx + 18, ly + 3), (235, 206, 170), -1)
    cv2.rectangle(img, (lx, ly - 11), (lx + 18, ly + 3), colour, 2)
    w, _ = _text(img, "quartiles, median, 1.5 IQR whiskers", (lx + 24, ly + 1), 0.45)
    lx += w + 40
    cv2.circle(img, (lx + 6, ly - 4), 3, SERIES_COLOURS[1], -1, cv2.LINE_AA)
    w, _ = _text(img, points_label, (lx + 16, ly + 1), 0.45)
    lx += w + 40
    if any(r is not None for r in references):
        cv2.rectangle(img, (lx, ly - 11), (lx + 14, ly + 3), INK, 2)
        _text(img, reference_label, (lx + 22, ly + 1), 0.45)
    return _write(img, path)
