"""Epsilon-greedy with a decaying exploration rate."""

from __future__ import annotations

import math
from dataclasses import replace

import torch

from service.policies.base import Decisions, Policy


class EpsilonGreedy(Policy):
    """Greedy, plus: each applicant the model rejects is accepted anyway with probability eps_t.

    Exploring in the bank-loan problem can only mean lending (a reject reveals nothing), so the
    coin is tossed for the model's rejects. With ``t`` the number of batches decided so far
    (0 for the first) and ``u = min(t / horizon, 1)``::

        linear:       eps_t = epsilon_start + (epsilon_end - epsilon_start) * u
        exponential:  eps_t = epsilon_start * (epsilon_end / epsilon_start) ** u

    The defaults reach 0.1% at t = 2000, as in the paper (section 4: "a decayed schedule,
    dropping to 0.1% exploration by T=2000"); the start value, 0.2, is the authors' code's.

    Parameters
    ----------
    epsilon_start, epsilon_end
        Exploration probability at the first batch and from ``horizon`` on.
    horizon
        Batches over which it decays.
    schedule
        ``"linear"`` or ``"exponential"``.
    hidden, lr, steps, batch_size, seed, weight_decay, optimizer
        The base network and its training, as in :class:`~service.policies.base.Policy`.

    Examples
    --------
    >>> policy = EpsilonGreedy(n_features=3, horizon=100)
    >>> round(policy.epsilon(50), 4)
    0.1005
    """

    def __init__(
        self,
        n_features: int,
        epsilon_start: float = 0.2,
        epsilon_end: float = 0.001,
        horizon: int = 2000,
        schedule: str = "linear",
        hidden: int = 40,
        lr: float = 0.01,
        steps: int = 100,
        batch_size: int = 32,
        seed: int = 0,
        weight_decay: float = 0.0,
        optimizer: str = "adam",
    ):
        if schedule not in ("linear", "exponential"):
            raise ValueError(f"schedule must be 'linear' or 'exponential', got {schedule!r}")
        if not (0 < epsilon_end <= 1 and 0 < epsilon_start <= 1):
            raise ValueError("need epsilon_start and epsilon_end in (0, 1]")
        super().__init__(n_features, hidden, lr, steps, batch_size, seed, weight_decay, optimizer)
        self.epsilon_start = epsilon_start
        self.epsilon_end = epsilon_end
        self.horizon = horizon
        self.schedule = schedule

    def epsilon(self, t: int) -> float:
        """The exploration probability at batch ``t``."""
        u = min(t / self.horizon, 1.0) if self.horizon > 0 else 1.0
        if self.schedule == "linear":
            return self.epsilon_start + (self.epsilon_end - self.epsilon_start) * u
        return self.epsilon_start * math.exp(u * math.log(self.epsilon_end / self.epsilon_start))

    def _decide(self, X: torch.Tensor) -> Decisions:
        logits = self._model.logits(X)
        coin = torch.from_numpy(self._rng.random(len(X)) < self.epsilon(self._n_batches))
        greedy = Decisions.from_logits(logits, logits)
        explore = coin.numpy() & ~greedy.accept
        # Decisions is frozen: the coin's accepts make a new one, the greedy one is left as is
        return replace(
            greedy, accept=greedy.accept | explore, exploratory=greedy.exploratory | explore
        )
