"""Greedy: lend iff the model trained on the accepted data says so."""

from __future__ import annotations

import torch

from service.policies.base import Decisions, Policy


class Greedy(Policy):
    """Accept iff ``f_theta(x) >= 0``, ``theta`` fitted on the accepted, labelled data only.

    The baseline that gets stuck: an applicant it wrongly rejects never produces the label that
    would correct it (paper, section 1). Hyper-parameters as in :class:`Policy`.

    Examples
    --------
    >>> import numpy as np
    >>> policy = Greedy(n_features=2, seed=0)
    >>> X = np.array([[0.0, 1.0], [1.0, 0.0]], dtype=np.float32)
    >>> policy.decide(X).accept.tolist()  # no data yet: the first batch is accepted whole
    [True, True]
    >>> policy.learn(X, np.array([1, 0]))
    >>> len(policy.decide(X))
    2
    """

    def _decide(self, X: torch.Tensor) -> Decisions:
        logits = self._model.logits(X)
        return Decisions.from_logits(logits, logits)
