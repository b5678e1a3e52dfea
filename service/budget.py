"""The exploration budget: a cap on what a policy's exploration may cost over a window of batches.

``{"max_accepts": int, "max_expected_loss": float, "window_batches": int}`` (each optional;
``window_batches`` 1 by default): over the last ``window_batches`` decides, this one included,
exploratory accepts number at most ``max_accepts`` and their expected loss sums to at most
``max_expected_loss``. The expected loss of an exploratory accept is its probability of default
under the base model, ``1 - p_base``: the chance the loan lent only to learn is not repaid. The
cold start's accept-all batch is exploratory (there is no model yet; ``p_base`` = 0.5) and counts.

Within a batch the exploratory accepts with the best base-model odds (highest ``p_base``) are kept,
one by one while both caps hold; the others become rejects. Applied after ``max_exploratory``.

Examples
--------
>>> import numpy as np
>>> from service.policies import Decisions
>>> d = Decisions.accept_all(4)
>>> d.p_base[:] = [0.9, 0.2, 0.6, 0.4]
>>> capped = cap_exploration(d, {"max_expected_loss": 0.5}, Spent(0, 0.0))
>>> capped.accept.tolist()
[True, False, True, False]
"""

from __future__ import annotations

from typing import Any

import numpy as np

from service.domain import Spent
from service.policies import Decisions

__all__ = ["Spent", "cap_exploration", "left"]


def cap_exploration(decisions: Decisions, budget: dict[str, Any], spent: Spent) -> Decisions:
    """``decisions`` with the exploratory accepts the budget cannot pay for turned to rejects."""
    explore = np.flatnonzero(decisions.exploratory & decisions.accept)
    if len(explore) == 0:
        return decisions
    accepts_left = budget.get("max_accepts")
    loss_left = budget.get("max_expected_loss")
    accepts_left = None if accepts_left is None else accepts_left - spent.accepts
    loss_left = None if loss_left is None else loss_left - spent.expected_loss
    keep = np.zeros(len(decisions), bool)
    for i in explore[np.argsort(-decisions.p_base[explore], kind="stable")]:
        loss = 1.0 - float(decisions.p_base[i])
        if accepts_left is not None and accepts_left < 1:
            break
        if loss_left is not None and loss > loss_left + 1e-12:
            break  # the rest have worse odds: each would cost more
        keep[i] = True
        accepts_left = None if accepts_left is None else accepts_left - 1
        loss_left = None if loss_left is None else loss_left - loss
    dropped = np.zeros(len(decisions), bool)
    dropped[explore] = ~keep[explore]
    if not dropped.any():
        return decisions
    return Decisions(
        decisions.accept & ~dropped,
        decisions.p_base,
        decisions.p_decide,
        decisions.exploratory & ~dropped,
        decisions.pseudo_labelled,
    )


def left(budget: dict[str, Any], spent: Spent) -> dict[str, Any]:
    """What the budget has left for the next batch, given the spend of its window."""
    accepts, loss = budget.get("max_accepts"), budget.get("max_expected_loss")
    return {
        "window_batches": budget.get("window_batches", 1),
        "spent_accepts": spent.accepts,
        "spent_expected_loss": spent.expected_loss,
        "left_accepts": None if accepts is None else max(0, accepts - spent.accepts),
        "left_expected_loss": None if loss is None else max(0.0, loss - spent.expected_loss),
    }
