"""A simulated sonographer scanning one subject, and a periodic calibration motion.

She acts on what she perceives, never on the ground truth (usdemo/sim/perception.py):
she puts the probe on the acoustic window at the textbook starting view, reads the
thickness of the soft layers on the screen under light contact and presses until she
feels the probe sink by her habitual share of it (her reference force). Then she
repeats: explore (moves around the best-looking view she has seen, each judged by the
image she sees at its end, keeping what looks better), approach that view, and hold
it while the image keeps looking as good, with small drift, the force wandering about
her reference, and now and then a lapse: too soft, too hard, pushed sideways, rocked.
The good share that results is measured, not steered (docs/phantom.md).
"""

from __future__ import annotations

import numpy as np
from scipy.ndimage import gaussian_filter1d
from scipy.spatial.transform import Rotation

from usdemo.errors import ConfigError
from usdemo.sim.frames import wxyz_from_rotation
from usdemo.sim.perception import EYE_SIZE as EYE_SIZE_PX
from usdemo.sim.perception import Eyes, perceived_layer_thickness_mm, population_prior
from usdemo.sim.quality import SENSOR_TO_TIP_M
from usdemo.sim.subject import Subject, force_for_compression, indentation_mm
from usdemo.sim.trajectory import (TABLE_RATE_HZ, Demonstration, check_duration, min_jerk,
                                   table_times)

GOOD_FRACTION_TARGET = 0.378  # the paper's share of good frames, for comparison only
FRICTION = 0.25  # gel-on-skin friction coefficient while sliding
SLIDE_SPEED_MM_S = 2.0  # speed at which sliding friction is half developed
BREATHING_FORCE_N = 0.35  # contact force swing with the patient's breathing
HABITUAL_COMPRESSION = (0.13, 0.21)  # share of the layers a sonographer presses in, by habit
LIGHT_CONTACT_N = 1.5  # the touch at which she reads the layers
EXPLORE_SIGMA_DEG = (7.0, 9.0, 12.0)  # first search steps: out of plane, in plane, about the beam
SWEEP_AXIS_P = (0.4, 0.25, 0.35)  # which way she sweeps: fan (out of plane), rock (in plane), rotate
SWEEP_GLANCES = 7  # images she judges along one sweep
LAPSES = ("soft", "hard", "push", "rock")
LAPSE_MIX = (0.30, 0.32, 0.25, 0.13)
LAPSE_RATE = 0.3  # chance that a step of a hold is a lapse
SWITCH_MARGIN = 1.1  # a view must look this much better than her best before she trusts it
LOST_VIEW = 0.6  # she leaves a hold when the image scores below this share of her best


def _smoothstep(x):
    x = np.clip(x, 0.0, 1.0)
    return x * x * (3.0 - 2.0 * x)


def _band_noise(rng, n: int, channels: int, sigma_s: float, rms: float) -> np.ndarray:
    """Gaussian-smoothed noise, n samples at TABLE_RATE_HZ, rms ``rms`` per channel.

    Smoothed at a coarser rate (about ten samples per sigma) and interpolated up, which
    keeps an hour-long table cheap; the result is band-limited well below that rate.
    """
    rate = min(TABLE_RATE_HZ, max(100.0, 10.0 / sigma_s))
    step = TABLE_RATE_HZ / rate
    m = int(np.ceil(n / step)) + 2
    smooth = gaussian_filter1d(rng.standard_normal((m, channels)), sigma_s * rate, axis=0, mode="wrap")
    fine = np.arange(n) / step
    out = np.column_stack([np.interp(fine, np.arange(m), smooth[:, c]) for c in range(channels)])
    return out * (rms / max(float(out.std()), 1e-12))


class _Knots:
    """Targets of one group of channels at rest points; min-jerk moves in between."""

    def __init__(self, value):
        self.t = [0.0]
        self.v = [np.atleast_1d(np.asarray(value, dtype=np.float64))]

    @property
    def last(self) -> np.ndarray:
        return self.v[-1]

    def add(self, t: float, value=None):
        self.t.append(t)
        self.v.append(self.last if value is None else np.atleast_1d(np.asarray(value, dtype=float)))

    def evaluate(self, times: np.ndarray, rate: bool = False):
        kt, kv = np.asarray(self.t), np.asarray(self.v)
        if len(kt) == 1:
            kt, kv = np.array([0.0, 1.0]), np.vstack([kv, kv])
        value = min_jerk(times, kt, kv)
        if not rate:
            return value
        eps = 1e-4
        return value, (min_jerk(times + eps, kt, kv) - min_jerk(times - eps, kt, kv)) / (2 * eps)


class _Planner:
    def __init__(self, subject: Subject, duration_s: float, seed: int, eyes: Eyes):
        self.s = subject
        self.eyes = eyes
        self.rng = np.random.default_rng([int(seed) & 0xFFFFFFFF, subject.index, 0xD3E0])
        self.times = table_times(duration_s)
        n, r = len(self.times), self.rng
        self.tremor = {
            # a slow sway and a faint physiological tremor
            "rot": (_band_noise(r, n, 3, 0.04, np.radians(0.3))
                    + _band_noise(r, n, 3, 0.008, np.radians(0.06))),
            "off": _band_noise(r, n, 2, 0.08, 0.12),
            "fz": _band_noise(r, n, 1, 0.03, 0.22)[:, 0],
            "push": _band_noise(r, n, 2, 0.04, 0.25),
            "moment": _band_noise(r, n, 2, 0.04, 0.003),
            "tz": _band_noise(r, n, 1, 0.04, 0.002)[:, 0],
        }
        self.tremor["off_rate"] = np.gradient(self.tremor["off"], 1.0 / TABLE_RATE_HZ, axis=0)
        self.prior = population_prior()
        self.knots = {"rot": _Knots(np.zeros(3)), "off": _Knots(np.zeros(2)), "fz": _Knots(0.0),
                      "push": _Knots(np.zeros(2)), "moment": _Knots(np.zeros(2))}
        self.t = 0.0
        self.phases: list[tuple[float, float, str]] = []
        self.rows: list[np.ndarray] = []
        self.done = 0  # table rows evaluated so far
        # What she has seen: the best-looking view so far (as a rotation vector) and its score.
        self.belief = self.prior
        self.belief_off = np.zeros(2)
        self.belief_score = 0.0
        self.sigma = np.radians(np.array(EXPLORE_SIGMA_DEG))
        self.reference_n = 0.0  # her force at first stable contact
        self.looks = 0

    # -- building blocks ----------------------------------------------------------
    def step(self, duration: float, **targets):
        """Move every group named in targets to its new value over ``duration`` seconds."""
        self.t += duration
        for name, knots in self.knots.items():
            knots.add(self.t, targets.get(name))

    def look(self) -> float:
        """Score the image she sees at the rest point just reached."""
        k = self.knots
        fz = float(k["fz"].last[0])
        push, moment = k["push"].last, k["moment"].last
        wrench = np.array([push[0], push[1], fz, -SENSOR_TO_TIP_M * push[1] + moment[0],
                           SENSOR_TO_TIP_M * push[0] + moment[1], 0.0])
        self.looks += 1
        return self.eyes.look(k["rot"].last, wrench, k["off"].last, self.t, self.looks)

    def look_at(self, rotvec, fz: float, offset, t: float) -> float:
        """Score the image at a point she passes through (no lateral push assumed)."""
        self.looks += 1
        return self.eyes.look(rotvec, np.array([0.0, 0.0, fz, 0.0, 0.0, 0.0]), offset, t, self.looks)

    def hold_force(self, spread: float = 0.12) -> float:
        return float(self.reference_n * self.rng.uniform(1.0 - spread, 1.0 + spread))

    def perturbed(self, sigma) -> np.ndarray:
        return (self.belief * Rotation.from_rotvec(self.rng.normal(0.0, 1.0, 3) * sigma)).as_rotvec()

    # -- phases -------------------------------------------------------------------
    def place(self):
        r, s, t0 = self.rng, self.s, self.t
        # Vertical on the window first, then tilted to the textbook starting view.
        self.step(r.uniform(0.6, 1.0), fz=LIGHT_CONTACT_N)
        self.step(r.uniform(0.5, 0.8), rot=self.prior.as_rotvec())
        # She reads the layers under light contact and presses in by her habitual share.
        thickness = perceived_layer_thickness_mm(s, indentation_mm(s, LIGHT_CONTACT_N), r)
        travel = r.uniform(*HABITUAL_COMPRESSION) * (thickness + indentation_mm(s, LIGHT_CONTACT_N))
        self.reference_n = force_for_compression(s, travel / s.soft_layers_mm)  # where the tissue lets her sink that far
        self.step(r.uniform(0.5, 1.0), fz=self.reference_n)
        self.belief_score = self.first_score = self.look()
        self.phases.append((t0, self.t, "place"))

    def explore(self):
        """Sweeps through the best-looking view so far, one axis at a time, as sonographers
        fan and rotate the probe: she glances at the image along each sweep and keeps
        the orientation that looked best."""
        r, t0 = self.rng, self.t
        sweeps = int(r.integers(5, 8)) if self.belief_score == self.first_score else int(r.integers(2, 5))
        for _ in range(sweeps):
            axis = int(r.choice(3, p=SWEEP_AXIS_P))
            amplitude = r.uniform(1.0, 2.0) * self.sigma[axis]
            unit = np.eye(3)[axis]
            start = (self.belief * Rotation.from_rotvec(-amplitude * unit)).as_rotvec()
            fz = self.reference_n * r.uniform(0.7, 1.3)
            off = np.clip(self.belief_off + r.normal(0.0, 1.0, 2), -6.0, 6.0)
            self.step(r.uniform(0.4, 0.8), rot=start, off=off, fz=fz, push=r.normal(0.0, 0.5, 2),
                      moment=r.normal(0.0, 0.003, 2))
            t_start, duration = self.t, r.uniform(1.0, 1.8)
            self.step(duration, rot=(self.belief * Rotation.from_rotvec(amplitude * unit)).as_rotvec())
            best_angle, best_seen = None, -1.0
            for angle in np.linspace(-amplitude, amplitude, SWEEP_GLANCES):
                rotvec = (self.belief * Rotation.from_rotvec(angle * unit)).as_rotvec()
                t = t_start + duration * (angle + amplitude) / (2 * amplitude)
                seen = self.look_at(rotvec, fz, off, t)
                if seen > best_seen:
                    best_angle, best_seen = angle, seen
            # A second look at the best-looking angle before she trusts it.
            chosen = (self.belief * Rotation.from_rotvec(best_angle * unit)).as_rotvec()
            best_seen = (best_seen + self.look_at(chosen, fz, off, self.t) + self.look_at(chosen, fz, off, self.t)) / 3.0
            if best_seen > SWITCH_MARGIN * self.belief_score:
                self.belief = self.belief * Rotation.from_rotvec(best_angle * unit)
                self.belief_off, self.belief_score = off, best_seen
                self.sigma[axis] = max(self.sigma[axis] * 0.7, np.radians(2.0))
            else:
                self.sigma[axis] = min(self.sigma[axis] * 1.15, np.radians(EXPLORE_SIGMA_DEG[axis]))
        self.phases.append((t0, self.t, "explore"))

    def approach(self) -> float:
        r, t0 = self.rng, self.t
        self.step(r.uniform(0.6, 1.2), rot=self.perturbed(np.radians(1.0)), off=self.belief_off,
                  fz=self.hold_force(), push=r.normal(0.0, 0.3, 2), moment=r.normal(0.0, 0.002, 2))
        seen = self.look()
        # The same view looks a little different each time (breathing, speckle): she keeps
        # a running impression of how good her best view is.
        self.belief_score = 0.5 * (self.belief_score + seen)
        self.phases.append((t0, self.t, "approach"))
        return seen

    def hold(self, duration: float):
        r, t0 = self.rng, self.t
        end = self.t + duration
        # Now and then a lapse of a second or so: too soft, too hard, a sideways push or a rocked face.
        k = 0
        while end - self.t > 0.3:
            targets = dict(rot=self.perturbed(np.radians(1.2)), fz=self.hold_force(),
                           off=self.belief_off + r.normal(0.0, 0.4, 2),
                           push=r.normal(0.0, 0.3, 2), moment=r.normal(0.0, 0.002, 2))
            lapse = r.choice(LAPSES, p=LAPSE_MIX) if r.random() < LAPSE_RATE else "none"
            if lapse != "none":
                if lapse == "soft":
                    targets["fz"] = self.reference_n * r.uniform(0.35, 0.65)
                elif lapse == "hard":
                    targets["fz"] = self.reference_n * r.uniform(1.7, 2.6)
                elif lapse == "push":
                    a = r.uniform(0, 2 * np.pi)
                    targets["push"] = self.reference_n * r.uniform(0.45, 0.8) * np.array([np.cos(a), np.sin(a)])
                else:
                    targets["moment"] = np.array([0.0, r.choice([-1, 1]) * r.uniform(0.025, 0.04)])
            self.step(min(r.uniform(0.6, 1.2), end - self.t), **targets)
            k += 1
            if self.look() < LOST_VIEW * self.belief_score:
                break  # the view has gone: look for it again
        self.phases.append((t0, self.t, "hold"))

    # -- evaluation ---------------------------------------------------------------
    def evaluate(self, i0: int, i1: int) -> np.ndarray:
        t = self.times[i0:i1]
        trem = {k: v[i0:i1] for k, v in self.tremor.items()}
        rot = Rotation.from_rotvec(self.knots["rot"].evaluate(t)) * Rotation.from_rotvec(trem["rot"])
        off, off_rate = self.knots["off"].evaluate(t, rate=True)
        off = off + trem["off"]
        off_rate = off_rate + trem["off_rate"]
        intended = self.knots["fz"].evaluate(t)[:, 0]
        touch = _smoothstep(intended / 1.0)  # no contact, no force
        s = self.s
        breath = BREATHING_FORCE_N * np.sin(2 * np.pi * t / s.breathing_period_s + s.breathing_phase)
        fz = np.clip(intended + touch * (trem["fz"] + breath), 0.0, None)
        speed = np.linalg.norm(off_rate, axis=1, keepdims=True)
        drag = FRICTION * fz[:, None] * off_rate / (speed + SLIDE_SPEED_MM_S)
        drag_probe = rot.inv().apply(np.column_stack([drag, np.zeros(len(t))]))[:, :2]
        shear = drag_probe + touch[:, None] * (self.knots["push"].evaluate(t) + trem["push"])
        moment = touch[:, None] * (self.knots["moment"].evaluate(t) + trem["moment"])
        wrench = np.column_stack([shear[:, 0], shear[:, 1], fz,
                                  -SENSOR_TO_TIP_M * shear[:, 1] + moment[:, 0],
                                  SENSOR_TO_TIP_M * shear[:, 0] + moment[:, 1],
                                  touch * trem["tz"]])
        return np.column_stack([wxyz_from_rotation(rot), wrench, off])

    def run(self, duration_s: float) -> np.ndarray:
        r = self.rng
        self.place()
        while self.t < duration_s:
            self.explore()
            seen = self.approach()
            # She holds long when the view looks as good as the best she has seen.
            good_looking = seen >= 0.85 * self.belief_score
            self.hold(r.uniform(3.0, 8.0) if good_looking else r.uniform(1.0, 2.5))
        return self.evaluate(0, len(self.times))


def demonstrate(subject: Subject, duration_s: float, seed: int = 0) -> Demonstration:
    """A simulated sonographer's session of ``duration_s`` seconds on ``subject``.

    She sees the subject through the phantom's images (textures seeded by ``seed``) and
    never reads the ground truth.
    """
    from usdemo.sim.phantom import Phantom

    duration = check_duration(duration_s)
    eyes = Eyes(Phantom(subject, seed=seed, max_render_px=EYE_SIZE_PX))
    planner = _Planner(subject, duration, seed, eyes)
    table = planner.run(duration)
    phases = tuple((a, min(b, duration), n) for a, b, n in planner.phases if a < duration)
    demo = Demonstration(subject, duration, seed, table, kind="demonstration", phases=phases)
    demo.reference_force_n = planner.reference_n
    return demo


_AXES = {"in_plane": 1, "out_of_plane": 0, "about_beam": 2}


def periodic_motion(subject: Subject, duration_s: float, freq_hz: float = 1.0,
                    amplitude_deg: float = 8.0, seed: int = 0, axis: str = "in_plane") -> Demonstration:
    """The probe rocked sinusoidally about the subject's best view, at constant force.

    ``axis="in_plane"`` rocks the beam within the image plane, so the kidney slides
    sideways in the image by about depth*tan(angle): a one-dimensional image motion
    to cross-correlate with the orientation for video-vs-pose lag calibration (the
    lag must be under half a period to be unambiguous).
    """
    duration = check_duration(duration_s)
    if not (0.0 < float(freq_hz) <= 20.0):
        raise ConfigError(f"periodic motion frequency must be in (0, 20] Hz, got {freq_hz!r}")
    if not (0.0 <= float(amplitude_deg) <= 45.0):
        raise ConfigError(f"periodic motion amplitude must be in [0, 45] degrees, got {amplitude_deg!r}")
    if axis not in _AXES:
        raise ConfigError(f"periodic motion axis must be one of {sorted(_AXES)}, got {axis!r}")
    rng = np.random.default_rng([int(seed) & 0xFFFFFFFF, subject.index, 0xCA1])
    t = table_times(duration)
    n = len(t)
    rotvec = _band_noise(rng, n, 3, 0.04, np.radians(0.1))
    rotvec[:, _AXES[axis]] += np.radians(amplitude_deg) * np.sin(2 * np.pi * float(freq_hz) * t)
    rot = subject.best_rotation * Rotation.from_rotvec(rotvec)
    lo, hi = subject.force_window_n
    wrench = np.zeros((n, 6))
    wrench[:, 2] = 0.5 * (lo + hi) + _band_noise(rng, n, 1, 0.05, 0.1)[:, 0]
    offset = np.broadcast_to(np.asarray(subject.best_offset_mm), (n, 2))
    table = np.column_stack([wxyz_from_rotation(rot), wrench, offset])
    return Demonstration(subject, duration, seed, table, kind="periodic",
                         phases=((0.0, duration, "periodic"),))
