"""Small, fast hyper-parameters for the policies' behaviour tests.

Imported by its bare name (``from policy_helpers import SMALL``), like ``tests/api/api_helpers``:
a test module cannot import ``conftest`` (plain ``pytest`` does not put the repository root on
``sys.path``, and a conftest is not meant to be imported as a module).
"""

from __future__ import annotations

from typing import Any

import numpy as np

from service.policies import POLICIES, Decisions, Policy

SMALL: dict[str, Any] = {"steps": 10, "hidden": 8}  # fast policies for behaviour tests
SMALL_BY_ALGORITHM: dict[str, dict[str, Any]] = {name: dict(SMALL) for name in POLICIES} | {
    "plot": {**SMALL, "clone_steps": 20, "epsilon": 0.5},
}


def play_batches(
    policy: Policy, X: np.ndarray, y: np.ndarray, batches: int, batch: int = 16, seed: int = 0
) -> list[tuple[np.ndarray, Decisions]]:
    """Decide i.i.d. batches and teach the policy the labels of the accepted rows only; the rows
    and decisions of each batch."""
    rng = np.random.default_rng(seed)
    history = []
    for _ in range(batches):
        rows = rng.integers(0, len(X), size=batch)
        decisions = policy.decide(X[rows])
        accepted = rows[decisions.accept]
        policy.learn(X[accepted], y[accepted])
        history.append((rows, decisions))
    return history
