"""Shared fixtures: small data for policy tests.

Plain helpers (not fixtures) live in importable modules: ``policies/policy_helpers.py``,
``api/api_helpers.py``."""

from __future__ import annotations

import numpy as np
import pytest


@pytest.fixture
def two_blobs() -> tuple[np.ndarray, np.ndarray]:
    """400 points in 3-D: y = 1 where the first coordinate is positive."""
    rng = np.random.default_rng(7)
    X = rng.standard_normal((400, 3)).astype(np.float32)
    return X, (X[:, 0] > 0).astype(np.int64)
