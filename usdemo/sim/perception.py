"""What the simulated sonographer perceives: a view score read off the rendered image,
the thickness of the soft layers she reads on the screen, the probe travel she feels.

Nothing here reads the ground truth (q*, the best view, the compression window): the
view score is computed from pixels alone, the layer thickness is what the screen shows
(the deformed fat + muscle above the kidney) read with a person's error, and the felt
force is the wrench she applies.
"""

from __future__ import annotations

import functools

import cv2
import numpy as np
from scipy.spatial.transform import Rotation

from usdemo.sim import display
from usdemo.sim.frames import wxyz_from_rotation
from usdemo.sim.subject import best_view_rotation

EYE_SIZE = 96  # pixels of the frame she judges (a glance, not a measurement)
BLUR_PX = 1.5  # she judges the shapes, not the speckle
TEMPLATE_MM = (55.0, 32.0)  # half width and half height of the remembered view around the kidney
LATERAL_SLACK_MM = 12.0  # how far off the middle she still accepts the kidney
ATLAS_SEED = 777  # the textbook subject's population: not any scanned subject
THICKNESS_ERROR = 0.08  # relative error of reading the layer thickness off the screen


def population_prior() -> Rotation:
    """The textbook starting view (where the kidney lies in most people in this posture):
    tilted 11.5 degrees towards -x, the long axis 7.5 degrees from +x inclined by 12.5."""
    tilt, direction, depth = np.radians(11.5), np.radians(180.0), 80.0
    centre = np.array([depth * np.tan(tilt) * np.cos(direction), depth * np.tan(tilt) * np.sin(direction), depth])
    psi, inc = np.radians(7.5), np.radians(12.5)
    long_axis = np.array([np.cos(inc) * np.cos(psi), np.cos(inc) * np.sin(psi), np.sin(inc)])
    return best_view_rotation((0.0, 0.0), centre, long_axis)


@functools.lru_cache(maxsize=2)
def textbook_view(size: int = EYE_SIZE) -> np.ndarray:
    """Her memory of a long-axis kidney view: another person's kidney (the textbook
    subject, population ATLAS_SEED) at its best view, blurred, cropped around the organ."""
    from usdemo.sim.phantom import Phantom
    from usdemo.sim.subject import force_for_compression, make_subject

    atlas = make_subject(1, seed=ATLAS_SEED)
    fz = force_for_compression(atlas, float(np.mean(atlas.compression_window)))
    image = Phantom(atlas, seed=ATLAS_SEED, max_render_px=size).render(
        atlas.best_quat_wxyz, [0.0, 0.0, fz, 0.0, 0.0, 0.0], atlas.best_offset_mm, size=(size, size))
    geo = display.sector(size, size)
    g = _blurred(image)
    row = int(round((atlas.target_depth_mm - geo.z0_mm) / geo.mm_per_px))
    hr, hc = int(TEMPLATE_MM[1] / geo.mm_per_px), int(TEMPLATE_MM[0] / geo.mm_per_px)
    c = size // 2
    return np.ascontiguousarray(g[row - hr: row + hr, c - hc: c + hc])


def _blurred(image: np.ndarray) -> np.ndarray:
    return cv2.GaussianBlur(image[..., 0].astype(np.float32), (0, 0), BLUR_PX)


class Eyes:
    """Scores how much a frame looks like a long-axis view of the kidney (pixels only).

    She compares what she sees with her memory of a textbook long-axis view
    (:func:`textbook_view`): the best normalised correlation of the blurred frame with
    it, over any depth (people differ in how deep the kidney lies) and a small lateral
    slack (LATERAL_SLACK_MM) around the middle of the sector. The textbook kidney is
    not the subject's: its best view is never the one she is looking for.
    """

    def __init__(self, phantom):
        self.phantom = phantom
        self.template = textbook_view(EYE_SIZE)
        self._slack = int(LATERAL_SLACK_MM / display.sector(EYE_SIZE, EYE_SIZE).mm_per_px)
        self.looks = 0

    def frame(self, rotvec, wrench, offset, t: float, frame_index: int) -> np.ndarray:
        q = wxyz_from_rotation(Rotation.from_rotvec(rotvec))
        return self.phantom.render(q, wrench, offset, size=(EYE_SIZE, EYE_SIZE), frame_index=frame_index, time_s=t)

    def score_image(self, image: np.ndarray) -> float:
        match = cv2.matchTemplate(_blurred(image), self.template, cv2.TM_CCOEFF_NORMED)
        c = match.shape[1] // 2
        return float(max(match[:, max(0, c - self._slack): c + self._slack + 1].max(), 0.0))

    def look(self, rotvec, wrench, offset, t: float, frame_index: int) -> float:
        self.looks += 1
        return self.score_image(self.frame(rotvec, wrench, offset, t, frame_index))


def perceived_layer_thickness_mm(subject, indentation_mm: float, rng: np.random.Generator) -> float:
    """Fat + muscle as she reads it on the screen under light contact, with a reading error."""
    visible = subject.fat_mm + subject.muscle_mm - indentation_mm
    return float(visible * np.exp(rng.normal(0.0, THICKNESS_ERROR)))
