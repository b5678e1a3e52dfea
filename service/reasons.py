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
applicants (0 before any). Deterministic. The moved rows' logits come from the policy's
``occluded_base_logits`` (for the network, a shift of its first layer: linear in the inputs) or,
for a plain logit function, one batched forward pass over ``rejected x inputs`` rows
(``bench/bench_reasons.py`` gives the cost of both).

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


Occlusion = Callable[[np.ndarray, np.ndarray, Sequence[Sequence[int]]], np.ndarray]
"""``(X, reference, groups) -> (n, len(groups))``: each row's logit with group g's columns moved
to the reference."""


def occlude_by_forward(logits: Callable[[np.ndarray], np.ndarray]) -> Occlusion:
    """An :data:`Occlusion` from any logit function: one forward pass of every moved row."""

    def occluded(X: np.ndarray, reference: np.ndarray, groups: Sequence[Sequence[int]]):
        n, k = len(X), len(groups)
        moved = np.repeat(X[:, None, :], k, axis=1)  # (n, k, d): row i with input g at r_g
        for g, columns in enumerate(groups):
            moved[:, g, columns] = reference[columns]
        return logits(moved.reshape(n * k, -1)).reshape(n, k)

    return occluded


def explain(
    logits: Callable[[np.ndarray], np.ndarray],
    X: np.ndarray,
    groups: Sequence[FeatureGroup],
    reference: np.ndarray,
    top: int = TOP,
    occluded: Occlusion | None = None,
) -> list[list[dict[str, Any]]]:
    """Per row of ``X``: its reasons, ``[{"field", "effect"}]``, most negative effect first.

    ``occluded`` gives the moved rows' logits (:data:`Occlusion`); by default a forward pass of
    ``logits`` over every moved row."""
    if len(X) == 0:
        return []
    occluded = occluded or occlude_by_forward(logits)
    moved = occluded(X, reference, [group.columns for group in groups])
    effects = logits(X)[:, None] - moved
    order = np.argsort(effects, axis=1, kind="stable")[:, :top]  # most negative first
    values = np.take_along_axis(effects, order, axis=1)
    names = [group.name for group in groups]
    return [
        [
            {"field": names[g], "effect": v}
            for g, v in zip(row_order, row_values, strict=True)
            if v < 0
        ]
        for row_order, row_values in zip(order.tolist(), values.tolist(), strict=True)
    ]
