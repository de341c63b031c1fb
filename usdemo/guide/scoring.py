"""Scorers: Q(S_t, P', F') for a batch of candidates, the image embedded once per decision.

Every candidate of one decision shares the current image S_t, so its 128-d embedding
is computed once (:meth:`QualityNet.embed_image`) and the pose/force branch and head
run for all candidates in one batch (:meth:`QualityNet.head_from_embedding`). The
paper's way, the whole network per candidate, is :class:`FullForwardScorer`, kept for
the benchmark and for the test that both give the same numbers.

:meth:`Scorer.dropout_q` gives the model's own spread for the accept rule's margin
(usdemo/guide/margin.py): the head run with its dropout drawing masks, one mask per pass
shared by every row of the pass.
"""

from __future__ import annotations

import abc
import time

import numpy as np
import torch

from usdemo.model.frames import resize_frames


class Scorer(abc.ABC):
    """Scores candidates of one image: ``begin(image)`` once, then ``score`` any number of times.

    ``evaluations`` counts the (P, F) pairs scored since construction; ``embed_s`` the
    time spent on the last image.
    """

    name = "scorer"

    def __init__(self):
        self.evaluations = 0
        self.embed_s = 0.0

    @abc.abstractmethod
    def begin(self, image: np.ndarray | None, context=None) -> None:
        """Take the current image (H, W, 3) uint8 RGB; ``context`` is scorer-specific."""

    def set_state(self, state) -> None:
        """The probe state the image was taken at (a ProbeState). A model that scores moves
        from it (objective move, move-rank) needs it; others ignore it. ``begin`` forgets it."""

    @abc.abstractmethod
    def _score(self, quats: np.ndarray, wrenches: np.ndarray) -> np.ndarray: ...

    def score(self, quats: np.ndarray, wrenches: np.ndarray) -> np.ndarray:
        """(K, 4) wxyz and (K, 6) -> (K,) quality in [0, 1]."""
        quats, wrenches = np.atleast_2d(quats), np.atleast_2d(wrenches)
        self.evaluations += len(quats)
        return np.asarray(self._score(quats, wrenches), dtype=np.float64)

    def dropout_q(self, quats: np.ndarray, wrenches: np.ndarray, passes: int, seed: int) -> np.ndarray | None:
        """(passes, K) quality of K states with the model's dropout on, or None: this scorer has no spread."""
        return None


def image_tensor(image: np.ndarray, size: int) -> torch.Tensor:
    """One (H, W, 3) uint8 RGB frame -> (1, 3, size, size) float in [0, 1], resized as training does."""
    pixels = resize_frames(np.asarray(image, dtype=np.uint8)[None], size)
    return torch.from_numpy(pixels).float().div_(255.0)


def check_model_for_guidance(ckpt: dict, checkpoint, allow_flat: bool = False) -> str | None:
    """Refuse a model guidance cannot use; return a one-line note on what is not known, else None.

    - a model that also takes a force-reference input (guidance proposes 6-axis wrenches only);
    - a model whose Q barely depends on pose and force: its recorded sensitivity (the mean
      |change of logit| when (P, F) moves within the bound, usdemo.model.sensitivity) is
      below ``FLAT_RATIO`` x the logit's spread across frames, so every candidate of a
      decision scores the same and the proposal is noise. ``allow_flat`` lets an evaluation
      score such a model on purpose. A checkpoint written before the figure was recorded
      is not refused: the note says its sensitivity is unknown.
    """
    from usdemo.errors import ConfigError
    from usdemo.model.sensitivity import FLAT_RATIO, is_flat

    if (ckpt.get("config") or {}).get("force_reference"):
        raise ConfigError(f"{checkpoint}: this model also takes the recording's force reference as input, which "
                          "guidance does not supply; guide with a model trained without --force-reference")
    figure = ckpt.get("sensitivity")
    flat = is_flat(figure)
    if flat and not allow_flat:
        raise ConfigError(f"{checkpoint}: this model's Q barely depends on pose and force (sensitivity "
                          f"{figure['sensitivity']:.3g} vs spread {figure['spread']:.3g} of the logit, under "
                          f"{FLAT_RATIO:g} x): it cannot rank moves; retrain it with the pose/force branch's own "
                          "rate (--branch-lr-scale, default 10) and more joint epochs")
    if flat is None:
        return (f"{checkpoint}: its pose/force sensitivity is unknown (trained before usdemo recorded it): "
                "whether its Q can rank moves was not checked")
    return None


class ModelScorer(Scorer):
    """The learned Q: p(good) of a :class:`QualityNet`, one embedding per image."""

    name = "model"

    def __init__(self, model, image_size: int | None = None, batch: int = 16384):
        super().__init__()
        self.model = model.eval()
        self.image_size = int(image_size or model.encoder.preset.image_size)
        self.batch = int(batch)
        self._embedding: torch.Tensor | None = None
        self._state: tuple[torch.Tensor, torch.Tensor] | None = None
        self.moves = bool(getattr(model, "moves", False))

    def begin(self, image, context=None) -> None:
        t0 = time.perf_counter()
        with torch.inference_mode():
            self._embedding = self.model.embed_image(image_tensor(image, self.image_size))
        self._state = None
        self.embed_s = time.perf_counter() - t0

    def set_state(self, state) -> None:
        self._state = (torch.as_tensor(np.asarray(state.quat_wxyz)[None], dtype=torch.float32),
                       torch.as_tensor(np.asarray(state.wrench)[None], dtype=torch.float32))

    def _logits(self, p: torch.Tensor, f: torch.Tensor) -> torch.Tensor:
        now = self._state if self.moves else (None, None)
        return self.model.head_from_embedding(self._embedding, p, f, *now)

    def _score(self, quats, wrenches):
        if self._embedding is None:
            raise RuntimeError("ModelScorer.score before begin(image)")
        if self.moves and self._state is None:
            raise RuntimeError("a move model scores moves from a state: call set_state(current) after begin(image)")
        out = []
        with torch.inference_mode():
            for i in range(0, len(quats), self.batch):
                p = torch.as_tensor(quats[i:i + self.batch], dtype=torch.float32)
                f = torch.as_tensor(wrenches[i:i + self.batch], dtype=torch.float32)
                out.append(torch.softmax(self._logits(p, f), dim=1)[:, 1].double().numpy())
        return np.concatenate(out) if out else np.zeros(0)

    def dropout_q(self, quats, wrenches, passes, seed):
        """(passes, K) Q of K states with the head's dropout drawing masks (None without dropout in the head).

        The embedding stays the eval-mode one of ``begin``. In each pass every dropout layer of
        the head draws one mask and applies it to all K rows alike (a hook replaces the layer's
        eval-mode identity with ``x * mask / keep``), so the K states of a pass are compared
        under one sample of the model: two equal states score exactly alike in every pass. The
        masks come from a generator seeded by ``seed``. Not counted in ``evaluations``.
        """
        drops = [m for m in self.model.head.modules() if isinstance(m, torch.nn.Dropout) and m.p > 0.0]
        if not drops:
            return None
        if self._embedding is None:
            raise RuntimeError("ModelScorer.dropout_q before begin(image)")
        if self.moves and self._state is None:
            raise RuntimeError("a move model scores moves from a state: call set_state(current) after begin(image)")
        quats, wrenches = np.atleast_2d(quats), np.atleast_2d(wrenches)
        k, passes = len(quats), int(passes)
        generator = torch.Generator().manual_seed(int(seed))

        def shared_mask(module, inputs, output):
            x = inputs[0]
            keep = 1.0 - module.p
            mask = torch.bernoulli(torch.full((passes, *x.shape[1:]), keep, dtype=x.dtype), generator=generator)
            return x * (mask / keep).repeat_interleave(k, dim=0)  # rows are laid out pass by pass

        handles = [m.register_forward_hook(shared_mask) for m in drops]
        try:
            with torch.inference_mode():
                p = torch.as_tensor(np.tile(quats, (passes, 1)), dtype=torch.float32)
                f = torch.as_tensor(np.tile(wrenches, (passes, 1)), dtype=torch.float32)
                q = torch.softmax(self._logits(p, f), dim=1)[:, 1].double().numpy()
        finally:
            for h in handles:
                h.remove()
        return q.reshape(passes, k)


class FullForwardScorer(ModelScorer):
    """The paper's way: the whole network (image encoder included) for every candidate."""

    name = "full-forward"

    def begin(self, image, context=None) -> None:
        self._image = image_tensor(image, self.image_size)
        self._embedding = None
        self._state = None
        self.embed_s = 0.0

    def _score(self, quats, wrenches):
        out = np.empty(len(quats))
        now = self._state if self.moves else (None, None)
        with torch.inference_mode():
            for i in range(len(quats)):
                p = torch.as_tensor(quats[i:i + 1], dtype=torch.float32)
                f = torch.as_tensor(wrenches[i:i + 1], dtype=torch.float32)
                out[i] = float(torch.softmax(self.model(self._image, p, f, *now), dim=1)[0, 1])
        return out

    def dropout_q(self, quats, wrenches, passes, seed):
        with torch.inference_mode():
            self._embedding = self.model.embed_image(self._image)
        try:
            return super().dropout_q(quats, wrenches, passes, seed)
        finally:
            self._embedding = None


class FunctionScorer(Scorer):
    """Any batched function of (quats, wrenches, context) -> quality; ignores the image.

    The closed-loop oracle is one: the phantom's q* at the probe's true skin position,
    which ``begin`` receives as ``context``.
    """

    def __init__(self, function, name: str = "function"):
        super().__init__()
        self.function = function
        self.name = name
        self._context = None

    def begin(self, image, context=None) -> None:
        self._context = context
        self.embed_s = 0.0

    def _score(self, quats, wrenches):
        return self.function(quats, wrenches, self._context)
