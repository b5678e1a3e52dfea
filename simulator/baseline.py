"""The regret baseline: the policies' network trained on the whole data set."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch

from service.policies.network import MLP
from service.policies.trainer import Trainer
from simulator.datasets import Dataset


@dataclass(frozen=True)
class Baseline:
    """What the full-data model decides on every row of a data set.

    Attributes
    ----------
    accept
        Row-wise ``p(x) >= 0.5``.
    accuracy
        Agreement of ``accept`` with the labels.
    """

    accept: np.ndarray
    accuracy: float


def fit_baseline(
    dataset: Dataset, steps: int = 20_000, hidden: int = 40, lr: float = 0.01, seed: int = 0
) -> Baseline:
    """Train input -> ``hidden`` ReLU -> logit on all of ``dataset`` (20,000 Adam steps of
    minibatch 32, as the authors did) and decide every row with it."""
    rng = np.random.default_rng(seed)
    model = MLP(dataset.n_features, hidden, rng)
    X, y = torch.from_numpy(dataset.X), torch.from_numpy(dataset.y.astype(np.float32))
    Trainer(lr=lr).fit(model, X, y, len(X), steps, rng)
    accept = (model.logits(X) >= 0).numpy()
    return Baseline(accept=accept, accuracy=float((accept == (dataset.y == 1)).mean()))
