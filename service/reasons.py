"""Reasons for a rejection: which inputs lowered the base model's score the most.

For an applicant ``x`` and each input ``g`` (a schema field, all of a categorical field's one-hot
columns together, or ``x<i>`` of a vector), the effect of ``g`` is the change in the base model's
logit from moving that input to the reference applicant's value, the others kept::

    effect_g(x) = f(x) - f(x with x_g := r_g)

A negative effect lowered the score: putting the input at the reference would raise it by
``-effect``. The reasons are the (at most) 3 most negative effects, largest in size first, named
by input; inputs with no negative effect are not reasons.

The reference applicant ``r``: for a schema policy each numeric field at its frozen mean (0 after
standardisation) and each categorical field at its mode among the policy's labelled applicants
(the first listed category if it has none yet); for a vector policy the mean of its labelled
applicants (0 before any). Deterministic, and one batched forward pass of the base network over
``rejected x inputs`` rows (``bench/bench_reasons.py`` gives its cost).

Examples
--------
>>> import numpy as np
>>> weights = np.array([2.0, -1.0, 0.5])
>>> logits = lambda X: X @ weights
>>> groups = [FeatureGroup(name, [i]) for i, name in enumerate("abc")]
>>> explain(logits, np.array([[-1.0, 2.0, 1.0]]), groups, np.zeros(3))
[[{'field': 'a', 'effect': -2.0}, {'field': 'b', 'effect': -2.0}]]
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from typing import Any

import numpy as np

from service.encoding import FeatureGroup

TOP = 3


def reference_applicant(
    labelled_mean: np.ndarray, groups: Sequence[FeatureGroup], schema: bool
) -> np.ndarray:
    """The reference ``r`` (see the module) from the mean of the labelled encoded rows: for a
    ``schema`` policy each categorical field at its mode and each numeric one at 0 (its mean),
    for a vector policy the mean itself."""
    if not schema:
        return labelled_mean.astype(np.float32)
    reference = np.zeros_like(labelled_mean, dtype=np.float32)
    for group in groups:
        if group.categorical:
            reference[group.columns[int(np.argmax(labelled_mean[group.columns]))]] = 1.0
    return reference


def explain(
    logits: Callable[[np.ndarray], np.ndarray],
    X: np.ndarray,
    groups: Sequence[FeatureGroup],
    reference: np.ndarray,
    top: int = TOP,
) -> list[list[dict[str, Any]]]:
    """Per row of ``X``: its reasons, ``[{"field", "effect"}]``, most negative effect first."""
    if len(X) == 0:
        return []
    n, k = len(X), len(groups)
    moved = np.repeat(X[:, None, :], k, axis=1)  # (n, k, d): row i with input g at r_g
    for g, group in enumerate(groups):
        moved[:, g, group.columns] = reference[group.columns]
    base = logits(X)
    effects = base[:, None] - logits(moved.reshape(n * k, -1)).reshape(n, k)
    reasons = []
    for row in effects:
        order = np.argsort(row, kind="stable")[:top]
        reasons.append(
            [{"field": groups[g].name, "effect": float(row[g])} for g in order if row[g] < 0]
        )
    return reasons
