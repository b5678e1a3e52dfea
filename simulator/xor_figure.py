"""The XOR illustration (paper, section 4, Fig. 2), as a trap that greedy falls into.

Four Gaussian clusters, two of which repay. The first ``arrives_at`` batches come from the two
defaulting clusters only; from then on all four arrive (a context shift, which the bank-loan
problem allows: only P(y | x) is stationary). Greedy accepts the first batch whole, learns that
everyone defaults, and from then on rejects everyone, so it never sees the label that would
correct it: a self-fulfilling rejection, on every seed. PLOT pseudo-labels a few of those
rejects as positive, lends to them, learns who repays, and moves its boundary.
"""

from __future__ import annotations

from collections.abc import Iterator
from pathlib import Path
from typing import Any

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np

from service.policies import Policy, make_policy
from simulator.baseline import Baseline
from simulator.clients import LocalClient, RecordingClient
from simulator.datasets import XOR_CENTRES, XOR_POSITIVE, load_xor, xor_cluster_ids
from simulator.protocol import Episode, run_episode


def late_positives_schedule(
    cluster_ids: np.ndarray, steps: int, batch: int, arrives_at: int, seed: int
) -> Iterator[np.ndarray]:
    """I.i.d. batches with replacement, from the defaulting clusters only before batch
    ``arrives_at`` and from all four after."""
    rng = np.random.default_rng(seed)
    early = np.flatnonzero(~np.isin(cluster_ids, XOR_POSITIVE))
    everyone = np.arange(len(cluster_ids))
    for t in range(steps):
        pool = early if t < arrives_at else everyone
        yield pool[rng.integers(0, len(pool), size=batch)]


def run_trap(
    algorithm: str,
    seed: int,
    batches: int = 60,
    batch: int = 32,
    arrives_at: int = 3,
    snapshots: tuple[int, ...] = (),
    **params: float,
) -> tuple[dict, Policy, list[tuple[int, np.ndarray]], float]:
    """Run ``algorithm`` through the late-cluster scenario.

    Returns the episode record, the policy, the deciding model's logits on a grid at each
    snapshot batch, and the acceptance rate of late-cluster applicants over the last third.
    """
    dataset = load_xor(seed=seed)
    clusters = xor_cluster_ids()
    baseline = Baseline(accept=dataset.y == 1, accuracy=1.0)  # the clusters are separable
    policy = make_policy(algorithm, 2, seed=seed, **params)
    client = RecordingClient(LocalClient(policy))
    schedule = list(late_positives_schedule(clusters, batches, batch, arrives_at, seed))
    grid = _grid()
    frames: list[tuple[int, np.ndarray]] = []

    def snapshot(t: int) -> None:
        if t + 1 in snapshots:
            frames.append((t + 1, _deciding_logits(policy, grid)))

    episode = Episode(batches, batch, seed)
    record = run_episode(client, dataset, baseline, episode, on_batch=snapshot, schedule=schedule)
    return record, policy, frames, client.late_repayer_rate(dataset.y, schedule)


def _grid(n: int = 120) -> np.ndarray:
    xs, ys = np.meshgrid(np.linspace(-3, 8, n), np.linspace(-5, 8, n))
    return np.column_stack([xs.ravel(), ys.ravel()]).astype(np.float32)


def _deciding_logits(policy: Policy, grid: np.ndarray) -> np.ndarray:
    if hasattr(policy, "decision_logits"):
        return policy.decision_logits(grid)
    return np.log(policy.predict_proba(grid)) - np.log1p(-policy.predict_proba(grid))


def draw_xor_boundaries(path: Path, seed: int = 0, snapshots: tuple[int, ...] = (5, 15, 30, 60)):
    """Greedy (top) and PLOT (bottom) decision regions at a few batches, over the data."""
    dataset, grid = load_xor(seed=seed), _grid()
    fig, axes = plt.subplots(2, len(snapshots), figsize=(3.2 * len(snapshots), 6.4))
    variants: list[tuple[str, dict[str, Any]]] = [("greedy", {}), ("plot", {"epsilon": 0.1})]
    for row, (algorithm, params) in enumerate(variants):
        _, _, frames, late_rate = run_trap(
            algorithm, seed, batches=max(snapshots), snapshots=snapshots, **params
        )
        for ax, (t, logits) in zip(axes[row], frames, strict=True):
            side = int(np.sqrt(len(grid)))
            ax.contourf(
                grid[:, 0].reshape(side, side),
                grid[:, 1].reshape(side, side),
                (logits >= 0).reshape(side, side),
                levels=[-0.5, 0.5, 1.5],
                colors=["#f3d0d0", "#cfe3cf"],
            )
            ax.scatter(*dataset.X[::8].T, c=np.where(dataset.y[::8] == 1, "k", "r"), s=3)
            ax.set_title(f"{algorithm}, batch {t}", fontsize=9)
            ax.set_xticks([]), ax.set_yticks([])
        axes[row][0].set_ylabel(f"accept rate of repayers {late_rate:.2f}", fontsize=8)
    centres = ", ".join(map(str, XOR_CENTRES))
    fig.suptitle(
        f"XOR, clusters {centres}; black = repays. repayers arrive from batch 4. "
        "Green: the deciding model lends.",
        fontsize=9,
    )
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
