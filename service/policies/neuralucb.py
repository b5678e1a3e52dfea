"""NeuralUCB (Zhou, Li and Gu, 2020) adapted to the bank-loan problem."""

from __future__ import annotations

from typing import Any

import torch

from service.policies.base import Decisions, Policy


class NeuralUCB(Policy):
    """Accept iff ``f(x) + nu * sqrt(g(x)^T Z^{-1} g(x)) >= 0``.

    ``g(x) = grad_theta f(x) / sqrt(hidden)`` is the network's gradient feature and
    ``Z = lam * I + sum_{labelled x_i} g(x_i) g(x_i)^T`` its design matrix (Zhou et al. 2020,
    Algorithm 1). What this implementation approximates, to stay O(|theta|) per point:

    - ``Z`` is kept diagonal (as in Zhou et al.'s experiments): ``Z_kk = lam + sum_i g_k(x_i)^2``;
    - each ``g(x_i)`` enters ``Z`` once, when the label of ``x_i`` arrives, at the weights of that
      moment (it is not recomputed as the network moves on);
    - the bonus is added to the logit and compared with 0 (lend iff the optimistic probability is
      >= 1/2), rather than to a reward on its own scale.

    The paper (section 4) sweeps ``nu`` over {0.1, 1, 4, 10} and reports the best.

    Parameters
    ----------
    nu
        Exploration scale.
    lam
        Ridge term of ``Z``.
    hidden, lr, steps, batch_size, seed, weight_decay, optimizer
        The base network and its training, as in :class:`~service.policies.base.Policy`.

    Examples
    --------
    >>> import numpy as np
    >>> policy = NeuralUCB(n_features=2, nu=1.0)
    >>> X = np.eye(2, dtype=np.float32)
    >>> _ = policy.decide(X); policy.learn(X, np.array([1, 0]))
    >>> decisions = policy.decide(X)
    >>> bool((decisions.p_decide >= decisions.p_base).all())  # the bonus is never negative
    True
    """

    def __init__(
        self,
        n_features: int,
        nu: float = 1.0,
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
        self.nu = nu
        self.lam = lam
        self._z_diag = torch.full_like(self._model.theta, lam)

    def _on_learn(self, X: torch.Tensor, y: torch.Tensor) -> None:
        self._z_diag += self._model.squared_gradient_sum(X) / self.hidden

    def _decide(self, X: torch.Tensor) -> Decisions:
        logits = self._model.logits(X)
        width = self._model.logit_gradients_squared(X, 1 / self._z_diag) / self.hidden
        return Decisions.from_logits(logits, logits + self.nu * width.sqrt())

    def _extra_state(self) -> dict[str, Any]:
        return {"z_diag": self._z_diag.clone()}

    def _load_extra_state(self, state: dict[str, Any]) -> None:
        self._z_diag.copy_(state["z_diag"])
