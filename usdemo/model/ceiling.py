"""What the phantom lets any model reach: predictors that read the phantom's image truth.

A network sees an image and, in Net1-Net4, the measured pose and wrench. On the phantom
the image shows only part of q* (its view and coupling, ``q_image``); the compression
window and the shear are known only through force. These predictors bound what
learning can do on the same folds, scored the same way as the ablation:

- ``image truth``: p_good = q_image, a perfect image reader with no learning;
- ``image truth, learned``: a classifier on q_image alone, trained on the fold's
  training subjects and their labels (it learns the threshold the labels imply);
- ``image truth + wrench``: the same classifier on q_image and the measured wrench, so
  the difference to the one above is what the wrench can add to a perfect image.

Each gives one :class:`usdemo.model.ablation_stats.HeldOut` per fold, so the ablation's
per-subject statistics apply unchanged.
"""

from __future__ import annotations

import numpy as np

from usdemo.errors import ConfigError
from usdemo.model.ablation_stats import HeldOut

PREDICTORS = ("image truth", "image truth, learned", "image truth + wrench")


def _classifier(seed: int):
    from sklearn.ensemble import HistGradientBoostingClassifier

    return HistGradientBoostingClassifier(max_iter=200, learning_rate=0.1, random_state=seed)


def ceiling(frames, splits, seed: int = 0) -> list[HeldOut]:
    """The predictors of :data:`PREDICTORS` on each split's test subjects (labels: ``frames.label``)."""
    if not np.all(frames.truth >= 0):
        raise ConfigError("the ceiling needs simulated recordings (the phantom's image truth q_image)")
    q_image = np.asarray(frames.q_image, dtype=np.float64)
    features = {"image truth, learned": q_image[:, None],
                "image truth + wrench": np.column_stack([q_image, np.asarray(frames.wrench, dtype=np.float64)])}
    out = []
    for run, split in enumerate(splits, start=1):
        test = np.asarray(split.test, dtype=np.int64)
        train = np.concatenate([split.train, split.val]).astype(np.int64)  # no checkpoint to choose
        out.append(HeldOut("image truth", 0, run, test, q_image[test]))
        for name, x in features.items():
            model = _classifier(seed).fit(x[train], frames.label[train])
            out.append(HeldOut(name, 0, run, test, model.predict_proba(x[test])[:, 1]))
    return out
