"""Guidance: from the current image, pose and force, propose the next pose and force (no Qt).

The paper's second contribution (Deng et al. 2021, Sec. III-C) and what usdemo adds:

- :class:`FeasibleSet` (D_P, D_F) from the training subjects' demonstrations, written
  into the run folder by training (:func:`load_for_run`, :func:`make_for_run`);
- samplers behind one interface (:func:`make_sampler`): ``paper``, ``cem``, ``gmm``, ``random``;
- :class:`Guide` and its :class:`Decision` (one image embedding per decision, every
  candidate scored in one batch by :class:`ModelScorer`); the accept rule's margin from the
  model's own dropout spread (:class:`MarginRule`, usdemo/guide/margin.py); the proposal in
  words, the turn as tilt and twist about the beam (usdemo/guide/advice.py);
- jobs in the protocol of usdemo/jobs.py: :func:`guide_recording`, the closed-loop
  evaluation on the phantom (:func:`usdemo.guide.closed_loop.guide_eval`) and the live
  loop (:func:`usdemo.guide.live.guide_live`).

See docs/guidance.md.
"""

from usdemo.guide.decision import Decision, Guide, ScoredState, load_guide
from usdemo.guide.feasible import FeasibleSet, FeasibleSetError, load_for_run, make_for_run, write_for_run
from usdemo.guide.geometry import Bound, ProbeState, canonical, geodesic_deg
from usdemo.guide.jobs import GuideRun, guide_recording, parse_frames
from usdemo.guide.margin import STAY, Margin, MarginRule
from usdemo.guide.samplers import SAMPLERS, Candidates, Sampler, make_sampler, uniform_in_bound
from usdemo.guide.scoring import FullForwardScorer, FunctionScorer, ModelScorer, Scorer

__all__ = [
    "SAMPLERS", "STAY", "Bound", "Candidates", "Decision", "FeasibleSet", "FeasibleSetError", "FullForwardScorer",
    "FunctionScorer", "Guide", "GuideRun", "Margin", "MarginRule", "ModelScorer", "ProbeState", "Sampler",
    "ScoredState", "Scorer",
    "canonical", "geodesic_deg", "guide_recording", "load_for_run", "load_guide", "make_for_run", "make_sampler",
    "parse_frames", "uniform_in_bound", "write_for_run",
]
