"""Phantom speed and label balance, on one core.

    .venv/bin/python bench/phantom.py [--quick] [--images docs/img/phantom-examples.png] [--proxy]

Prints rendering frames/s at 224x224, 640x480 and 1920x1080, q* evaluations/s,
state_at evaluations/s (vectorised and one time per call) and the share of good
frames per subject over 3 sessions of 120 s. Rates are per second of CPU time of
this single-threaded process. Figures, not pass/fail.
"""

from __future__ import annotations

import os

for _var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ[_var] = "1"

import argparse  # noqa: E402
import time  # noqa: E402

import cv2  # noqa: E402
import numpy as np  # noqa: E402

import _common  # noqa: F401, E402  this checkout's usdemo first
from usdemo.sim import Phantom, demonstrate, make_subjects  # noqa: E402
from usdemo.sim.quality import quality_terms  # noqa: E402

cv2.setNumThreads(1)


def _rate(fn, min_time_s: float) -> float:
    """Calls per second of this process's CPU time.

    CPU time, not wall time: single-threaded work on a shared machine is then timed
    as if it had the core to itself (other jobs only stretch the wall clock).
    """
    fn()  # warm caches
    n, start = 0, time.process_time()
    while True:
        fn()
        n += 1
        elapsed = time.process_time() - start
        if elapsed >= min_time_s:
            return n / elapsed


def example_images(path: str, panel: int = 300) -> None:
    """The documentation's example frames: start, good view, poor contact, high force."""
    s = make_subjects(5)[0]
    ph = Phantom(s, breathing=False)
    lo, hi = s.force_window_n
    best, offset = np.roll(s.best_rotation.as_quat(), 1), np.asarray(s.best_offset_mm)
    vertical = np.array([1.0, 0.0, 0.0, 0.0])
    cases = [
        ("start: vertical", vertical, [0, 0, 0.5 * (lo + hi), 0, 0, 0], (0.0, 0.0)),
        ("good view", best, [0, 0, 0.5 * (lo + hi), 0, 0, 0], offset),
        ("poor contact", best, [0, 0, 0.45 * lo, 0, -0.012, 0], offset),
        ("high force", best, [0, 0, 2.0 * hi, 0, 0, 0], offset),
    ]
    panels = []
    for i, (title, q, w, o) in enumerate(cases):
        img = np.ascontiguousarray(ph.render(q, w, o, size=(panel, panel), frame_index=i))
        q_star = ph.quality(q, w, o)
        cv2.putText(img, title, (8, 18), cv2.FONT_HERSHEY_SIMPLEX, 0.5, (230, 230, 230), 1, cv2.LINE_AA)
        cv2.putText(img, f"Fz {w[2]:.1f} N  q* {q_star:.2f}", (8, panel - 10), cv2.FONT_HERSHEY_SIMPLEX,
                    0.45, (230, 230, 230), 1, cv2.LINE_AA)
        panels.append(img)
    cv2.imwrite(path, cv2.cvtColor(np.hstack(panels), cv2.COLOR_RGB2BGR))
    print(f"wrote {path}")


def proxy_models(seconds: float = 120.0, rate_hz: float = 5.0) -> None:
    """Does force carry what the image does not? A weak pixel model with and without it.

    Frames of every subject (28x28 pixels, 60 principal components) and, optionally,
    the pose quaternion and the wrench, into gradient boosting; leave-one-subject-out.
    A stand-in for the real network: it only checks the ordering S < S+P < S+F.
    """
    from sklearn.decomposition import PCA
    from sklearn.ensemble import HistGradientBoostingClassifier
    from sklearn.model_selection import GroupKFold

    pixels, pose, force, labels, groups = [], [], [], [], []
    for s in make_subjects(5):
        ph = Phantom(s)
        t, st = demonstrate(s, seconds, seed=0).sample(rate_hz)
        for i, ti in enumerate(t):
            img = ph.render(st.quat_wxyz[i], st.wrench[i], st.offset_mm[i], size=(112, 112),
                            frame_index=int(ti * 30), time_s=float(ti))
            pixels.append(cv2.resize(img[..., 0], (28, 28), interpolation=cv2.INTER_AREA).ravel() / 255.0)
        pose.append(st.quat_wxyz)
        force.append(np.column_stack([st.wrench, np.hypot(st.wrench[:, 0], st.wrench[:, 1])]))
        labels.append(ph.label(st.quat_wxyz, st.wrench, st.offset_mm))
        groups.append(np.full(len(t), s.index))
    x, y, g = np.array(pixels), np.concatenate(labels), np.concatenate(groups)
    extra = {"P": np.vstack(pose), "F": np.vstack(force)}
    print(f"proxy models, leave-one-subject-out, {len(y)} frames, {100 * y.mean():.1f}% good:")
    for name in ("S", "S+P", "S+F", "S+P+F"):
        acc = []
        for train, test in GroupKFold(5).split(x, y, g):
            z = PCA(60, random_state=0).fit(x[train]).transform(x)
            feats = np.hstack([z] + [extra[k] for k in name.split("+")[1:]])
            clf = HistGradientBoostingClassifier(max_iter=200, random_state=0).fit(feats[train], y[train])
            acc.append(np.mean(clf.predict(feats[test]) == y[test]))
        print(f"  {name:6s} accuracy {100 * np.mean(acc):5.1f}%")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="shorter timings, one session per subject")
    parser.add_argument("--images", metavar="PNG", help="also write the documentation's example frames")
    parser.add_argument("--proxy", action="store_true",
                        help="also train small stand-in models on S, S+P, S+F, S+P+F (about a minute)")
    args = parser.parse_args()
    if args.images:
        example_images(args.images)
    t_min = 0.5 if args.quick else 2.0
    subjects = make_subjects(5)
    subject = subjects[0]
    t0 = time.perf_counter()
    phantom = Phantom(subject)
    print(f"phantom build (textures of one subject): {time.perf_counter() - t0:.3f} s")
    demo = demonstrate(subject, 60.0, seed=0)
    _, states = demo.sample(30.0)
    poses = list(zip(states.quat_wxyz, states.wrench, states.offset_mm))

    print("rendering, one core, per CPU second (frames along a demonstration):")
    for h, w in ((224, 224), (480, 640), (1080, 1920)):
        k = [0]

        def frame(h=h, w=w):
            q, f, o = poses[k[0] % len(poses)]
            phantom.render(q, f, o, size=(h, w), frame_index=k[0])
            k[0] += 1

        print(f"  {w}x{h}: {_rate(frame, t_min):7.1f} frames/s")

    n = 100_000
    rng = np.random.default_rng(0)
    idx = rng.integers(0, len(poses), n)
    q, f, o = states.quat_wxyz[idx], states.wrench[idx], states.offset_mm[idx]
    rate = _rate(lambda: phantom.quality(q, f, o), t_min) * n
    print(f"q* (vectorised, {n} poses per call): {rate:,.0f} evaluations/s")

    times = rng.uniform(0, demo.duration_s, 7000)
    rate = _rate(lambda: demo.state_at(times), t_min) * times.size
    print(f"state_at vectorised (7000 times per call): {rate:,.0f} evaluations/s "
          f"-> 7 kHz costs {100 * 7000 / rate:.2f}% of a core")
    seq = (10.0 + np.arange(7000) / 7000.0).tolist()

    def one_by_one():
        for t in seq:
            demo.state_at(t)

    rate = _rate(one_by_one, t_min) * len(seq)
    print(f"state_at one time per call (sequential, as a 7 kHz F/T twin): {rate:,.0f} evaluations/s "
          f"-> 7 kHz costs {100 * 7000 / rate:.2f}% of a core")

    seeds = (0,) if args.quick else (0, 1, 2)
    print(f"good frames at 30 Hz over {len(seeds)} x 120 s sessions (paper: 37.8%):")
    for s in subjects:
        fractions, by_force = [], []
        for seed in seeds:
            _, st = demonstrate(s, 120.0, seed).sample(30.0)
            terms = quality_terms(s, st.quat_wxyz, st.wrench, st.offset_mm)
            good = terms.total >= 0.5
            fractions.append(good.mean())
            by_force.append(np.mean((terms.view >= 0.5) & ~good))
        print(f"  {s.pseudonym}: good {100 * np.mean(fractions):5.1f}% "
              f"(sessions {', '.join(f'{100 * x:.1f}' for x in fractions)}); "
              f"view good but force bad: {100 * np.mean(by_force):4.1f}% of frames")
    if args.proxy:
        proxy_models()


if __name__ == "__main__":
    main()
