"""The incumbent credit rule of the ``--start incumbent`` scenario, and the history it decided.

A lender does not start from an accept-all batch: it starts from a loan book decided by the credit
rule it already had. Only the loans that rule granted have outcomes, so the new policy's starting
data carry that rule's selection bias, which is what can trap a greedy model.

The incumbent is a logistic-regression scorecard, built as follows (every number fixed here, none
tuned to favour a policy):

1. **Features**: a random subset of ``max(1, ceil(d / 4))`` of the data set's d encoded columns
   (a quarter, at least one), drawn without replacement. The scorecard never sees the other
   three quarters, so its ranking is informative wherever the kept columns carry signal, and
   biased everywhere: applicants who look good only on the columns it cannot see are ranked low.
2. **Sample**: ``min(200, pool)`` labelled rows drawn without replacement from the pool the
   history comes from (the whole data set for ``--order iid``, the history rows for
   ``--order file``). Small on purpose: an old scorecard fitted on a small study, not on the
   whole population.
3. **Scaling**: each kept column standardised with the sample's mean and population standard
   deviation (a zero standard deviation becomes 1), so that the penalty treats columns alike.
4. **Fit**: L2-penalised logistic regression, minimising
   ``sum_i [log(1 + exp(z_i)) - y_i z_i] + (lambda / 2) ||w||^2`` with ``z = X_s w + b``,
   ``lambda = 1`` and the intercept ``b`` unpenalised, by Newton's method in float64 numpy
   (at most 100 iterations, stopping when the largest step is below 1e-10). Deterministic: no
   random state once the features and the sample are drawn.
5. **Cut-off**: of the N history applicants (``--history``), the ``round(F N)`` with the highest
   scores are accepted (``--incumbent-accept F``; ties broken by position). The lowest accepted
   score is the incumbent's threshold: on later batches it would accept an applicant iff its
   score is at least that threshold. Where many applicants tie at the threshold (one-hot
   columns give few distinct scores; a sample of one class gives a constant scorecard), the
   rule lends to more of the later applicants than F: the history keeps exactly F, the rule
   all ties (the records' ``incumbent_*`` fields count the rule).

**A segment incumbent** (``--incumbent-segment``) is a harder test: a lender whose old rule
served one segment of the population only (one region, one age band, one product), so that its
book holds no outcome at all from the rest. It is the scorecard above, built on the segment:

6. **Segment**: one encoded column ``j`` and its median ``m_j`` over the pool; the segment is
   the applicants with ``x_j <= m_j``. The column is drawn uniformly among those whose segment
   holds between 25% and 75% of the pool (``SEGMENT_SHARE``), so that both sides are
   substantial (for a 0/1 column whose median is 0, the segment is the applicants without that
   attribute). A book with no such column is refused. With ``--order file`` the pool is the
   history's rows, the lender's past: the later applicants may split quite differently (on
   Bank, in time order, a macro-economic column can be nearly constant over the first rows).
7. The scorecard's sample (step 2) is drawn from the segment's rows of the pool, and it lends to
   the top ``round(F N_s)`` of the ``N_s`` history applicants inside the segment (the same N
   applicants as without a segment), to nobody outside it; on later batches it lends to an
   applicant iff the applicant is in the segment and scores at least the threshold.

Randomness: the feature subset and the sample come from ``default_rng((seed, 2))``, the history
applicants from ``default_rng((seed, 3))``, the segment's column from ``default_rng((seed, 4))``,
so the batches (``default_rng(seed)``) and delays (``default_rng((seed, 1))``) of an episode are
the same whatever its start, and a history without a segment is what it was before segments.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from simulator.datasets import Dataset

FEATURE_FRACTION = 0.25
"""Share of the encoded columns the scorecard uses (at least one column)."""
SAMPLE_SIZE = 200
"""Labelled rows the scorecard is fitted on (fewer if the pool is smaller)."""
L2_PENALTY = 1.0
"""``lambda`` of the penalty ``(lambda / 2) ||w||^2`` on the standardised columns' weights."""
NEWTON_ITERATIONS = 100
NEWTON_TOLERANCE = 1e-10
SEGMENT_SHARE = (0.25, 0.75)
"""The share of the pool a segment incumbent's segment may hold, both bounds included."""


@dataclass(frozen=True)
class Segment:
    """The applicants a segment incumbent serves: those with ``x[column] <= cut``.

    Examples
    --------
    >>> Segment(column=1, cut=0.0).contains(np.array([[5.0, 0.0], [5.0, 1.0]]))
    array([ True, False])
    """

    column: int
    cut: float

    def contains(self, X: np.ndarray) -> np.ndarray:
        """Whether each row of ``X`` is in the segment."""
        return np.asarray(X)[:, self.column] <= self.cut


@dataclass(frozen=True)
class Incumbent:
    """A fitted scorecard and its cut-off.

    Attributes
    ----------
    features
        Indices of the encoded columns it uses, sorted.
    mean, std
        The standardisation of those columns (from its sample).
    weights, bias
        The logistic regression on the standardised columns.
    threshold
        It accepts an applicant iff its score is at least this.
    segment
        The only applicants it lends to (a segment incumbent), or None for anyone.
    """

    features: np.ndarray
    mean: np.ndarray
    std: np.ndarray
    weights: np.ndarray
    bias: float
    threshold: float
    segment: Segment | None = None

    def score(self, X: np.ndarray) -> np.ndarray:
        """The scorecard's logit of repayment for each row of ``X`` (all d columns), float64."""
        Z = (np.asarray(X, np.float64)[:, self.features] - self.mean) / self.std
        return Z @ self.weights + self.bias

    def accepts(self, X: np.ndarray) -> np.ndarray:
        """Whether the incumbent would lend to each row of ``X``."""
        scored = self.score(X) >= self.threshold
        return scored if self.segment is None else scored & self.segment.contains(X)


@dataclass(frozen=True)
class History:
    """The loan book the incumbent left: who applied, whom it lent to.

    Attributes
    ----------
    incumbent
        The rule that decided it.
    rows
        Data set row of each of the N history applicants, in order.
    accepted
        The rows it lent to (a subset of ``rows``, in the same order): their outcomes are the
        new policy's starting data.
    """

    incumbent: Incumbent
    rows: np.ndarray
    accepted: np.ndarray


def fit_logistic(
    X: np.ndarray, y: np.ndarray, penalty: float = L2_PENALTY
) -> tuple[np.ndarray, float]:
    """L2-penalised logistic regression by Newton's method; the intercept is not penalised.

    Parameters
    ----------
    X
        ``(m, k)`` inputs (float64).
    y
        ``(m,)`` labels in {0, 1}.
    penalty
        ``lambda`` in ``sum_i logloss_i + (lambda / 2) ||w||^2``; must be > 0.

    Returns
    -------
    weights
        ``(k,)``.
    bias
        The intercept.

    Examples
    --------
    >>> X = np.array([[-2.0], [-1.0], [1.0], [2.0]])
    >>> w, b = fit_logistic(X, np.array([0, 0, 1, 1]))
    >>> bool(w[0] > 0), abs(b) < 1e-9
    (True, True)
    """
    m, k = X.shape
    A = np.hstack([X, np.ones((m, 1))])  # the last column carries the intercept
    ridge = np.full(k + 1, float(penalty))
    ridge[-1] = 1e-9  # keeps the Hessian invertible when the sample holds one class only
    theta = np.zeros(k + 1)
    y = np.asarray(y, np.float64)
    for _ in range(NEWTON_ITERATIONS):
        p = 1.0 / (1.0 + np.exp(-(A @ theta)))
        gradient = A.T @ (p - y) + ridge * theta
        hessian = (A * (p * (1.0 - p))[:, None]).T @ A + np.diag(ridge)
        step = np.linalg.solve(hessian, gradient)
        theta -= step
        if np.max(np.abs(step)) < NEWTON_TOLERANCE:
            break
    return theta[:k], float(theta[k])


def history_pool(dataset: Dataset, order: str, n_history: int) -> np.ndarray | None:
    """The rows the history is taken from: None for "any row" (``iid``), the first rows
    (``file``: the loan book's past, before the replayed batches)."""
    if order == "file":
        return np.arange(min(n_history, len(dataset.y)))
    return None


def choose_segment(pool: np.ndarray, seed: int) -> Segment:
    """The segment of a segment incumbent (step 6 of the module docstring), on the pool's rows.

    Raises
    ------
    ValueError
        If no column's segment holds between 25% and 75% of the pool.
    """
    cuts = np.median(pool, axis=0)
    shares = (pool <= cuts).mean(axis=0)
    low, high = SEGMENT_SHARE
    columns = np.flatnonzero((shares >= low) & (shares <= high))
    if len(columns) == 0:
        raise ValueError(
            "--incumbent-segment: no column of this data set splits it into a segment of "
            f"{low:.0%} to {high:.0%} of its rows"
        )
    column = int(np.random.default_rng((seed, 4)).choice(columns))
    return Segment(column, float(cuts[column]))


def build_history(
    dataset: Dataset,
    seed: int,
    n_history: int,
    accept_fraction: float,
    order: str = "iid",
    segment: bool = False,
) -> History:
    """Fit the incumbent and let it decide the N history applicants (module docstring).

    Parameters
    ----------
    dataset
        The population.
    seed
        The episode's seed.
    n_history
        N, history applicants: drawn with replacement for ``order="iid"``; the first N rows of
        the file for ``order="file"``.
    accept_fraction
        F in (0, 1]: the incumbent lends to its top ``round(F N)`` (of the ``N_s`` applicants
        in its segment, with ``segment``).
    order
        The episode's order, ``"iid"`` or ``"file"``.
    segment
        Build a segment incumbent (steps 6 and 7 of the module docstring).

    Raises
    ------
    ValueError
        If N < 1, F is not in (0, 1], the incumbent would lend to nobody, or (with
        ``segment``) no column makes a segment.
    """
    if n_history < 1:
        raise ValueError(f"--history must be at least 1, got {n_history}")
    if not 0 < accept_fraction <= 1:
        raise ValueError(f"--incumbent-accept must be in (0, 1], got {accept_fraction}")
    n, d = dataset.X.shape
    pool = history_pool(dataset, order, n_history)
    candidates = np.arange(n) if pool is None else pool
    served = None
    if segment:  # the pool's rows, not a copy of the whole data set when the pool is all of it
        served = choose_segment(dataset.X if pool is None else dataset.X[pool], seed)

    rng = np.random.default_rng((seed, 2))
    features = np.sort(rng.choice(d, size=max(1, math.ceil(FEATURE_FRACTION * d)), replace=False))
    if served is not None:
        candidates = candidates[served.contains(dataset.X[candidates])]
    sample = rng.choice(candidates, size=min(SAMPLE_SIZE, len(candidates)), replace=False)
    X_sample = dataset.X[np.ix_(sample, features)].astype(np.float64)
    mean = X_sample.mean(axis=0)
    std = X_sample.std(axis=0)
    std[~(std > 0)] = 1.0
    weights, bias = fit_logistic((X_sample - mean) / std, dataset.y[sample])

    draws = np.random.default_rng((seed, 3))
    rows = draws.integers(0, n, size=n_history) if pool is None else pool
    # the history applicants it may lend to, by position: everyone, or its segment's
    eligible = (
        np.arange(len(rows)) if served is None else np.flatnonzero(served.contains(dataset.X[rows]))
    )
    n_accept = math.floor(accept_fraction * len(eligible) + 0.5)
    if n_accept < 1:
        among = "history applicants" if served is None else "history applicants in its segment"
        raise ValueError(
            f"the incumbent accepts round({accept_fraction} x {len(eligible)} {among}) = 0 "
            "loans: raise --history or --incumbent-accept"
        )
    scorecard = Incumbent(features, mean, std, weights, bias, threshold=-np.inf)
    scores = scorecard.score(dataset.X[rows[eligible]])
    best = np.argsort(-scores, kind="stable")[:n_accept]
    top = np.sort(eligible[best])
    threshold = float(scores[best].min())
    incumbent = Incumbent(features, mean, std, weights, bias, threshold, served)
    return History(incumbent, rows, rows[top])
