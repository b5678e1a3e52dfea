"""Neural-LinUCB: LinUCB on the network's hidden-layer features (the authors' baseline)."""

from __future__ import annotations

from typing import Any

import torch

from service.policies.base import Decisions, Policy
from service.policies.design import HiddenDesign


class NeuralLinUCB(Policy):
    """Accept iff ``f(x) + alpha * sqrt(phi(x)^T A^{-1} phi(x)) >= 0``.

    ``phi(x) = [relu(W1^T x + b1), 1]`` are the hidden features and
    ``A = lam * I + sum_{labelled x_i} phi(x_i) phi(x_i)^T`` (Xu et al. 2020, "shallow
    exploration"). It is the NeuralUCB baseline of the PLOT paper's section 4 as the authors'
    code implements it, with ``alpha = 4``. Each ``phi(x_i)`` enters
    ``A`` when its label arrives, at the weights of that moment; the bonus is added to the logit.

    Parameters
    ----------
    alpha
        Exploration scale; the paper's grid is {0.1, 1, 4, 10}.
    lam
        Ridge term of ``A``.
    hidden, lr, steps, batch_size, seed, weight_decay, optimizer
        The base network and its training, as in :class:`~service.policies.base.Policy`.

    Examples
    --------
    >>> import numpy as np
    >>> policy = NeuralLinUCB(n_features=2, alpha=4.0)
    >>> X = np.eye(2, dtype=np.float32)
    >>> _ = policy.decide(X); policy.learn(X, np.array([1, 0]))
    >>> policy.decide(X).p_decide.shape
    (2,)
    """

    def __init__(
        self,
        n_features: int,
        alpha: float = 4.0,
        lam: float = 1.0,
        hidden: int = 40,
        lr: float = 0.01,
        steps: int = 100,
        batch_size: int = 32,
        seed: int = 0,
        weight_decay: float = 0.0,
        optimizer: str = "adam",
    ):
        super().__init__(n_features, hidden, lr, steps, batch_size, seed, weight_decay, optimizer)
        self.alpha = alpha
        self.lam = lam
        self._design = HiddenDesign(hidden, lam)

    def _on_learn(self, X: torch.Tensor, y: torch.Tensor) -> None:
        self._design.add(self._model, X)

    def _decide(self, X: torch.Tensor) -> Decisions:
        logits = self._model.logits(X)
        width = self._design.leverage(self._model, X).clamp_min(0).sqrt().float()
        return Decisions.from_logits(logits, logits + self.alpha * width)

    def _extra_state(self) -> dict[str, Any]:
        return {"design": self._design.state()}

    def _load_extra_state(self, state: dict[str, Any]) -> None:
        self._design.load(state["design"])
