"""SquareCB (Foster & Rakhlin 2020) from Vowpal Wabbit: the strongest linear baseline."""

from __future__ import annotations

from service.policies.vw_base import VWPolicy


class VWSquareCB(VWPolicy):
    """Vowpal Wabbit's ``--cb_explore_adf --squarecb``: inverse-gap weighting over two actions.

    VW regresses each action's cost (``-1`` repaid, ``+1`` defaulted, ``0`` reject; squared loss,
    ``--cb_type mtr``); with ``a*`` the action of lower estimated cost, ``K = 2`` actions and
    ``t`` the number of updates VW has made, the other action ``a`` gets probability::

        gamma_t = gamma_scale * t ** gamma_exponent
        p(a)    = 1 / (K + gamma_t * (c(a) - c(a*)))
        p(a*)   = 1 - p(a)

    so an applicant whose estimated reward is close to 0 is explored often, a clear case rarely,
    and exploration fades as ``t`` grows. The defaults are VW's own (gamma_scale 10,
    gamma_exponent 0.5, ``-l 0.5``, ``--power_t 0.5``), not tuned on the project's data sets. How
    decisions, propensities and outcomes are handled: :class:`~service.policies.vw_base.VWPolicy`.

    Parameters
    ----------
    gamma_scale
        VW's ``--gamma_scale``.
    gamma_exponent
        VW's ``--gamma_exponent``.
    learning_rate, power_t, interactions, seed
        As in :class:`~service.policies.vw_base.VWPolicy`.

    Examples
    --------
    >>> import numpy as np
    >>> policy = VWSquareCB(n_features=2, seed=0)
    >>> X = np.array([[1.0, 0.0], [-1.0, 0.0]], dtype=np.float32)
    >>> policy.decide(X).accept.tolist()  # nothing learnt yet: the first batch is accepted whole
    [True, True]
    >>> for _ in range(50):
    ...     policy.learn(X, np.array([1, 0]))  # the first row repays, the second defaults
    >>> decisions = policy.decide(X)
    >>> bool(decisions.p_base[0] > 0.5 > decisions.p_base[1])
    True
    >>> bool(0 < decisions.p_decide[1] < 0.5)  # the reject is still explored, a little
    True
    """

    def __init__(
        self,
        n_features: int,
        gamma_scale: float = 10.0,
        gamma_exponent: float = 0.5,
        learning_rate: float = 0.5,
        power_t: float = 0.5,
        interactions: str = "sa",
        seed: int = 0,
    ):
        if not gamma_scale > 0:
            raise ValueError(f"gamma_scale must be > 0, got {gamma_scale}")
        if not gamma_exponent >= 0:
            raise ValueError(f"gamma_exponent must be >= 0, got {gamma_exponent}")
        self.gamma_scale = gamma_scale
        self.gamma_exponent = gamma_exponent
        super().__init__(n_features, learning_rate, power_t, interactions, seed)

    def _exploration_arguments(self) -> str:
        return (
            f"--squarecb --gamma_scale {float(self.gamma_scale)!r} "
            f"--gamma_exponent {float(self.gamma_exponent)!r}"
        )
