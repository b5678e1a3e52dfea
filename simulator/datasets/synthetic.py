"""A realizable synthetic data set: labels drawn from a random ReLU teacher network."""

from __future__ import annotations

import numpy as np

from .base import Dataset

SYNTHETIC_ROWS = 20_000
SYNTHETIC_FEATURES = 10
SYNTHETIC_HIDDEN = 40  # the policies' hidden width, so a policy can represent the teacher
SYNTHETIC_LOGIT_STD = 3.0
SYNTHETIC_POSITIVE_FRACTION = 0.4  # share of rows with mu > 0.5


def load_synthetic(
    n: int = SYNTHETIC_ROWS,
    d: int = SYNTHETIC_FEATURES,
    hidden: int = SYNTHETIC_HIDDEN,
    seed: int = 0,
) -> Dataset:
    """Generate a logistic data set with a known ``mu = P(y = 1 | x)``.

    ``n`` rows (20,000 by default), x ~ N(0, I_d) with d = 10 (features not further
    standardised). A random teacher d -> ``hidden`` ReLU -> 1, weights and biases
    N(0, 1/fan_in), gives logits that are rescaled to standard deviation 3 and shifted by their
    60th percentile, so 40% of rows have mu > 0.5; ``mu = sigmoid(logit)``. Positive class:
    y ~ Bernoulli(mu) (about 41% of rows). Everything is drawn, in that order, from one
    ``np.random.default_rng(seed)``.

    Parameters
    ----------
    n, d, hidden
        Rows, input features and teacher hidden units.
    seed
        Seed of the generator; same seed, same data set.

    Returns
    -------
    dataset
        With ``mu`` set.
    """
    if n < 2 or d < 1 or hidden < 1:
        raise ValueError(f"need n >= 2, d >= 1, hidden >= 1; got n={n}, d={d}, hidden={hidden}")
    rng = np.random.default_rng(seed)
    # Round to float32 first so mu is exactly the teacher's output on the stored features.
    X = rng.standard_normal((n, d)).astype(np.float32).astype(np.float64)
    hidden_weights = rng.normal(scale=np.sqrt(1.0 / d), size=(d, hidden))
    hidden_bias = rng.normal(scale=np.sqrt(1.0 / d), size=hidden)
    output_weights = rng.normal(scale=np.sqrt(1.0 / hidden), size=hidden)

    logits = np.maximum(X @ hidden_weights + hidden_bias, 0.0) @ output_weights
    spread = float(logits.std())
    if spread == 0.0:
        raise ValueError(f"seed {seed}: the teacher network is constant; choose another seed")
    logits *= SYNTHETIC_LOGIT_STD / spread
    logits -= np.quantile(logits, 1.0 - SYNTHETIC_POSITIVE_FRACTION)
    mu = 1.0 / (1.0 + np.exp(-logits))
    y = (rng.random(n) < mu).astype(np.int64)

    return Dataset(
        name="synthetic",
        X=np.ascontiguousarray(X, dtype=np.float32),
        y=y,
        feature_names=[f"x{i + 1}" for i in range(d)],
        mu=mu,
    )
