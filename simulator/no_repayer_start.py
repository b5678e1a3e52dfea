"""A start that can stall PLOT for good: the accept-all first batch holds no repayer.

A book where 10% repay (``x_0 + x_1 > 1.8``, 8 Gaussian features; on Bank 11% do, and a first
batch of 32 without a repayer is 0.89^32, 2% of starts). The first batch comes from the
defaulters only, then i.i.d. batches. A model fitted on that batch is sure that everyone
defaults; if its margin then excludes every reject, nothing is pseudo-labelled, lent to or
learnt again (docs/RESULTS.md, rounds 10, 11 and 20).
"""

from __future__ import annotations

from typing import Any

import numpy as np

from service.policies import make_policy
from simulator.baseline import Baseline
from simulator.clients import LocalClient, RecordingClient
from simulator.datasets import Dataset
from simulator.protocol import Episode, run_episode


def keeps_lending(loans: int, rate: float) -> bool:
    """Whether a run went on lending and learning who repays: at least 20 loans after batch 1
    and more than 5% of the repayers lent to over the last third (the bar
    ``tests/simulator/test_protocol.py`` sets the default).

    >>> keeps_lending(25, 0.11), keeps_lending(6, 0.0), keeps_lending(60, 0.05)
    (True, False, False)
    """
    return loans >= 20 and rate > 0.05


def run_no_repayer_start(
    algorithm: str, seed: int, batches: int = 45, **params: Any
) -> tuple[int, float]:
    """Run ``algorithm`` from a first batch of defaulters: the loans granted after batch 1,
    and the share of repayers lent to over the last third of the batches."""
    rng = np.random.default_rng(seed)
    X = rng.normal(size=(4000, 8)).astype(np.float32)
    y = (X[:, 0] + X[:, 1] > 1.8).astype(np.int64)
    dataset = Dataset("no-repayer-first", X, y, [f"x{i}" for i in range(8)], mu=y.astype(float))
    client = RecordingClient(LocalClient(make_policy(algorithm, 8, seed=seed, **params)))
    defaulters = np.flatnonzero(y == 0)
    schedule = [defaulters[rng.integers(0, len(defaulters), 32)]]
    schedule += [rng.integers(0, len(y), 32) for _ in range(batches - 1)]
    baseline = Baseline(accept=y == 1, accuracy=1.0)
    run_episode(client, dataset, baseline, Episode(batches, 32, seed), schedule=schedule)
    loans = sum(int(client.decisions[t].accept.sum()) for t in range(1, batches))
    return loans, client.late_repayer_rate(y, schedule)
