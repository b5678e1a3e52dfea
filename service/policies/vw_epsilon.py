"""Epsilon-greedy from Vowpal Wabbit: a linear contextual bandit with uniform exploration."""

from __future__ import annotations

from service.policies.vw_base import VWPolicy


class VWEpsilon(VWPolicy):
    """Vowpal Wabbit's ``--cb_explore_adf --epsilon E``: greedy, with a fixed uniform coin.

    VW regresses each action's cost (``-1`` repaid, ``+1`` defaulted, ``0`` reject; squared loss,
    ``--cb_type mtr``); with ``a*`` the action of lower estimated cost and ``K = 2`` actions::

        p(a*) = 1 - epsilon + epsilon / K
        p(a)  = epsilon / K                  (the other action)

    so every applicant VW would reject is lent to with probability ``epsilon / 2``, at every
    step (no decay), and every applicant it would accept is refused with that probability. The
    defaults are VW's own (``--epsilon 0.05``, ``-l 0.5``, ``--power_t 0.5``), not tuned on the
    project's data sets. How decisions, propensities and outcomes are handled:
    :class:`~service.policies.vw_base.VWPolicy`.

    Parameters
    ----------
    epsilon
        VW's ``--epsilon``: the probability mass spread uniformly over both actions.
    learning_rate, power_t, interactions, seed
        As in :class:`~service.policies.vw_base.VWPolicy`.

    Examples
    --------
    >>> import numpy as np
    >>> policy = VWEpsilon(n_features=2, epsilon=0.1, seed=0)
    >>> X = np.array([[1.0, 0.0], [-1.0, 0.0]], dtype=np.float32)
    >>> policy.decide(X).accept.tolist()  # nothing learnt yet: the first batch is accepted whole
    [True, True]
    >>> policy.learn(X, np.array([1, 0]))  # the first row repays, the second defaults
    >>> [round(float(p), 3) for p in policy.decide(X).p_decide]  # 1 - 0.1 + 0.05 and 0.05
    [0.95, 0.05]
    """

    def __init__(
        self,
        n_features: int,
        epsilon: float = 0.05,
        learning_rate: float = 0.5,
        power_t: float = 0.5,
        interactions: str = "sa",
        seed: int = 0,
    ):
        if not 0 <= epsilon <= 1:
            raise ValueError(f"epsilon must be in [0, 1], got {epsilon}")
        self.epsilon = epsilon
        super().__init__(n_features, learning_rate, power_t, interactions, seed)

    def _exploration_arguments(self) -> str:
        return f"--epsilon {float(self.epsilon)!r}"
