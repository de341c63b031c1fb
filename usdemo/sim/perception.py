"""What the simulated sonographer perceives: a view score read off the rendered image,
the thickness of the soft layers she reads on the screen, the probe travel she feels.

Nothing here reads the ground truth (q*, the best view, the compression window): the
view score is computed from pixels alone, the layer thickness is what the screen shows
(the deformed fat + muscle above the kidney) read with a person's error, and the felt
force is the wrench she applies.
"""

from __future__ import annotations

import cv2
import numpy as np
from scipy.spatial.transform import Rotation

from usdemo.sim import display
from usdemo.sim.frames import wxyz_from_rotation
from usdemo.sim.subject import best_view_rotation

EYE_SIZE = 96  # pixels of the frame she judges (a glance, not a measurement)
SINUS_MM = (28.0, 8.0)  # semi-axes of the bright sinus she looks for (long, across)
RING_MM = (44.0, 19.0)  # ... and of the parenchyma around it
PELVIS_GAIN = 0.1  # weight of the dark pelvis line (grey levels) in the score
CENTRE_MM = 35.0  # she wants the kidney near the middle of the sector
THICKNESS_ERROR = 0.08  # relative error of reading the layer thickness off the screen


def population_prior() -> Rotation:
    """The textbook starting view (where the kidney lies in most people in this posture):
    tilted 11.5 degrees towards -x, the long axis 7.5 degrees from +x inclined by 12.5."""
    tilt, direction, depth = np.radians(11.5), np.radians(180.0), 80.0
    centre = np.array([depth * np.tan(tilt) * np.cos(direction), depth * np.tan(tilt) * np.sin(direction), depth])
    psi, inc = np.radians(7.5), np.radians(12.5)
    long_axis = np.array([np.cos(inc) * np.cos(psi), np.cos(inc) * np.sin(psi), np.sin(inc)])
    return best_view_rotation((0.0, 0.0), centre, long_axis)


def _ellipse(a_mm: float, b_mm: float, mm: float, r: int) -> np.ndarray:
    y, x = np.mgrid[-r:r + 1, -r:r + 1] * mm
    return ((x / a_mm) ** 2 + (y / b_mm) ** 2 <= 1.0).astype(np.float32)


class Eyes:
    """Scores how much a frame looks like a long-axis view of the kidney (pixels only).

    A matched filter for what a sonographer looks for: a long, level, bright renal
    sinus (SINUS_MM semi-axes) inside a darker parenchyma ring (RING_MM), near the
    middle of the sector. A section through the long axis shows the sinus long and
    level; tilting out of plane shrinks it, turning about the beam shortens it,
    rocking in plane tilts it and moves it sideways.
    """

    def __init__(self, phantom):
        self.phantom = phantom
        geo = display.sector(EYE_SIZE, EYE_SIZE)
        depth, mask = np.asarray(geo.depth), np.asarray(geo.mask).astype(bool)
        self._valid = mask & (depth > 30.0) & (depth < 140.0)
        mm = float(geo.mm_per_px)
        r = int(np.ceil(RING_MM[0] / mm)) + 1
        inner, outer = _ellipse(*SINUS_MM, mm, r), _ellipse(*RING_MM, mm, r)
        ring = outer - inner
        self._kernel = inner / inner.sum() - ring / ring.sum()
        self._inner = inner / inner.sum()
        x = np.broadcast_to(np.asarray(geo.x), (EYE_SIZE, EYE_SIZE))
        self._centre_weight = np.where(self._valid, np.exp(-0.5 * (x / CENTRE_MM) ** 2), 0.0).astype(np.float32)
        self.looks = 0

    def frame(self, rotvec, wrench, offset, t: float, frame_index: int) -> np.ndarray:
        q = wxyz_from_rotation(Rotation.from_rotvec(rotvec))
        return self.phantom.render(q, wrench, offset, size=(EYE_SIZE, EYE_SIZE), frame_index=frame_index, time_s=t)

    def score_image(self, image: np.ndarray) -> float:
        # A grey closing first: the thin dark pelvis inside the sinus belongs to the view.
        raw = cv2.GaussianBlur(image[..., 0], (0, 0), 0.7)
        closed = cv2.morphologyEx(raw, cv2.MORPH_CLOSE, np.ones((5, 5), np.uint8))
        gray = closed.astype(np.float32)
        response = cv2.filter2D(gray, -1, self._kernel, borderType=cv2.BORDER_CONSTANT) * self._centre_weight
        # The dark pelvis line inside the sinus (what the closing filled in) marks the
        # long axis through the hilum: the textbook sign of the right view.
        pelvis = cv2.filter2D(gray - raw.astype(np.float32), -1, self._inner, borderType=cv2.BORDER_CONSTANT)
        k = np.unravel_index(int(np.argmax(response)), response.shape)
        return float(max(response[k], 0.0) * (1.0 + PELVIS_GAIN * pelvis[k]))

    def look(self, rotvec, wrench, offset, t: float, frame_index: int) -> float:
        self.looks += 1
        return self.score_image(self.frame(rotvec, wrench, offset, t, frame_index))


def perceived_layer_thickness_mm(subject, indentation_mm: float, rng: np.random.Generator) -> float:
    """Fat + muscle as she reads it on the screen under light contact, with a reading error."""
    visible = subject.fat_mm + subject.muscle_mm - indentation_mm
    return float(visible * np.exp(rng.normal(0.0, THICKNESS_ERROR)))
