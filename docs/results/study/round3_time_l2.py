"""Round 3's per-batch cost: PLOT's default against ``l2_candidates`` 2 and 3.

    python docs/results/study/round3_time_l2.py

Adult (d = 108), B = 32, epsilon = 1 so the clone trains every batch (the last row of
``bench/bench_plot_step.py``, whose ``features`` and ``time_batches`` it uses), one torch thread.
"""

from __future__ import annotations

import statistics
import sys
from pathlib import Path

import numpy as np
import torch

sys.path.insert(0, str(Path(__file__).resolve().parents[3] / "bench"))
from bench_plot_step import features, time_batches

from service.policies import PLOT

VARIANTS = [
    ("plot", {}),
    ("plot:l2_candidates=2", {"l2_candidates": 2}),
    ("plot:l2_candidates=3", {"l2_candidates": 3}),
]


def main() -> None:
    torch.set_num_threads(1)
    X, y, source = features()
    rng = np.random.default_rng(0)
    print(f"features: {source}, d = {X.shape[1]}; 30 batches per cell; epsilon = 1\n")
    print("| policy | labelled rows | median ms / PLOT batch | p90 ms |")
    print("|---|---|---|---|")
    for label, params in VARIANTS:
        for n in (1_000, 10_000, 60_000):
            policy = PLOT(X.shape[1], epsilon=1.0, seed=0, **params)
            rows = rng.integers(0, len(X), size=n)
            policy.learn(X[rows], y[rows])
            time_batches(policy, X, 2, rng)  # warm-up
            times = time_batches(policy, X, 30, rng)
            print(
                f"| {label} | {n:,} | {statistics.median(times):.1f} "
                f"| {np.percentile(times, 90):.1f} |",
                flush=True,
            )


if __name__ == "__main__":
    main()
