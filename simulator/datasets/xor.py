"""The PLOT paper's XOR data set: four Gaussian clusters, two of each class."""

from __future__ import annotations

import numpy as np

from .base import Dataset

XOR_CENTRES: tuple[tuple[float, float], ...] = ((0.0, 5.0), (0.0, 0.0), (5.0, -2.0), (5.0, 5.0))
# Indices into XOR_CENTRES of the positive clusters, (0, 0) and (5, 5); the other two are negative.
XOR_POSITIVE: tuple[int, ...] = (1, 3)
XOR_VARIANCE = 0.5  # covariance 0.5 * I
XOR_FEATURE_NAMES = ["x1", "x2"]


def xor_cluster_ids(n_per_cluster: int = 1000) -> np.ndarray:
    """Return the cluster index (into ``XOR_CENTRES``) of each row of :func:`load_xor`.

    Rows are ordered cluster by cluster, so this is ``[0]*n, [1]*n, [2]*n, [3]*n``.

    Parameters
    ----------
    n_per_cluster
        Points per cluster, as passed to :func:`load_xor`.

    Returns
    -------
    labels
        int64, shape ``(4 * n_per_cluster,)``.
    """
    return np.repeat(np.arange(len(XOR_CENTRES), dtype=np.int64), n_per_cluster)


def load_xor(n_per_cluster: int = 1000, seed: int = 0) -> Dataset:
    """Generate the XOR data set of the PLOT paper.

    4 x ``n_per_cluster`` rows (4,000 by default), ordered cluster by cluster: rows
    ``[k * n_per_cluster, (k + 1) * n_per_cluster)`` come from ``XOR_CENTRES[k]`` (see
    :func:`xor_cluster_ids`). Each cluster is Gaussian with covariance 0.5 I around centres
    (0, 5), (0, 0), (5, -2), (5, 5). Positive class: clusters (0, 0) and (5, 5) (half the rows);
    the label is the cluster's class, so ``mu`` is exactly 1.0 or 0.0. Features, d = 2: the raw
    coordinates, not standardised, so plots read in the paper's coordinates.

    Parameters
    ----------
    n_per_cluster
        Points per cluster.
    seed
        Seed of ``np.random.default_rng``; same seed, same points.
    """
    if n_per_cluster < 1:
        raise ValueError(f"n_per_cluster must be at least 1, got {n_per_cluster}")
    rng = np.random.default_rng(seed)
    clusters = xor_cluster_ids(n_per_cluster)
    centres = np.asarray(XOR_CENTRES, dtype=np.float64)
    noise = rng.normal(scale=np.sqrt(XOR_VARIANCE), size=(clusters.size, 2))
    X = np.ascontiguousarray(centres[clusters] + noise, dtype=np.float32)
    y = np.isin(clusters, XOR_POSITIVE).astype(np.int64)
    return Dataset(
        name="xor",
        X=X,
        y=y,
        feature_names=list(XOR_FEATURE_NAMES),
        mu=y.astype(np.float64),
    )
