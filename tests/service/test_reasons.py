"""Reasons for a rejection: the network's first-layer shortcut equals moving each input and
running the network again."""

from __future__ import annotations

import numpy as np
import pytest

from service.encoding import FeatureGroup
from service.policies import make_policy
from service.reasons import explain, occlude_by_forward


@pytest.fixture(scope="module")
def trained():
    rng = np.random.default_rng(3)
    policy = make_policy("greedy", 12)
    X = rng.standard_normal((400, 12)).astype(np.float32)
    policy.learn(X, (X[:, 0] - X[:, 5] > 0).astype(np.float32))
    policy.decide(X[:32])  # trains the base model
    return policy, rng.standard_normal((20, 12)).astype(np.float32)


GROUPS = [
    FeatureGroup("one", [0]),
    FeatureGroup("pair", [1, 2], categorical=True),
    FeatureGroup("five", [3]),
    FeatureGroup("rest", [4, 5, 6, 7, 8, 9, 10, 11]),
]


def test_the_shortcut_equals_a_forward_pass_of_every_moved_row(trained):
    policy, X = trained
    reference = np.linspace(-1, 1, 12).astype(np.float32)
    columns = [group.columns for group in GROUPS]
    shortcut = policy.occluded_base_logits(X, reference, columns)
    forward = occlude_by_forward(policy.base_logits)(X, reference, columns)
    assert shortcut.shape == (20, 4)
    np.testing.assert_allclose(shortcut, forward, atol=1e-5)
    # and it moves what it says: the group "pair" moved is row 0 with columns 1-2 replaced
    moved = X[:1].copy()
    moved[0, [1, 2]] = reference[[1, 2]]
    assert shortcut[0, 1] == pytest.approx(policy.base_logits(moved)[0], abs=1e-5)


def test_explain_gives_the_same_reasons_either_way(trained):
    policy, X = trained
    reference = np.zeros(12, np.float32)
    served = explain(policy.base_logits, X, GROUPS, reference, occluded=policy.occluded_base_logits)
    generic = explain(policy.base_logits, X, GROUPS, reference)
    assert [[r["field"] for r in row] for row in served] == [
        [r["field"] for r in row] for row in generic
    ]
    for row_served, row_generic in zip(served, generic, strict=True):
        for a, b in zip(row_served, row_generic, strict=True):
            assert a["effect"] == pytest.approx(b["effect"], abs=1e-5)
    assert any(served), "some row must have a reason, or the comparison is empty"
