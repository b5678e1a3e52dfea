"""The incumbent scorecard, its history, and the --start incumbent episode."""

from __future__ import annotations

import math
from typing import Any

import numpy as np
import pytest

from service.policies import Decisions
from simulator.baseline import Baseline
from simulator.datasets import Dataset, load_dataset
from simulator.incumbent import build_history, fit_logistic
from simulator.protocol import Episode, batches, run_episode


@pytest.fixture(scope="module")
def synthetic() -> Dataset:
    return load_dataset("synthetic", seed=0)


class AcceptClient:
    """Accepts every applicant with an odd row sum, and records what it is given."""

    def __init__(self) -> None:
        self.imports: list[tuple[np.ndarray, np.ndarray]] = []
        self.learnt = 0
        self.decided = 0

    def decide(self, X: np.ndarray) -> tuple[list[Any], Decisions]:
        accept = np.arange(self.decided, self.decided + len(X)) % 2 == 1
        self.decided += len(X)
        half = np.full(len(X), 0.5)
        return list(range(len(X))), Decisions(accept, half, half, accept & False, accept & False)

    def feedback(self, ids: list[Any], X: np.ndarray, y: np.ndarray) -> None:
        self.learnt += len(y)

    def import_history(self, X: np.ndarray, y: np.ndarray) -> None:
        self.imports.append((X.copy(), y.copy()))


def test_fit_logistic_reaches_the_penalised_optimum():
    rng = np.random.default_rng(0)
    X = rng.normal(size=(150, 4))
    y = (X @ [1.0, -2.0, 0.0, 0.5] + rng.normal(size=150) > 0).astype(float)
    w, b = fit_logistic(X, y, penalty=1.0)
    p = 1 / (1 + np.exp(-(X @ w + b)))
    # the gradient of sum logloss + (1/2)||w||^2 vanishes (the intercept is not penalised)
    np.testing.assert_allclose(X.T @ (p - y) + w, 0, atol=1e-8)
    assert abs(np.sum(p - y)) < 1e-6
    assert w[0] > 0 > w[1]


def test_the_incumbent_is_built_as_documented(synthetic):
    history = build_history(synthetic, seed=3, n_history=1000, accept_fraction=0.3)
    incumbent = history.incumbent
    d = synthetic.n_features
    assert len(incumbent.features) == max(1, math.ceil(d / 4)) == 3
    assert len(set(incumbent.features.tolist())) == 3
    assert len(history.rows) == 1000 and len(history.accepted) == 300
    # its top 30% by score: every accepted score is >= every rejected one
    scores = incumbent.score(synthetic.X[history.rows])
    accepted = np.isin(np.arange(1000), np.sort(np.argsort(-scores, kind="stable")[:300]))
    assert scores[accepted].min() >= scores[~accepted].max()
    assert scores[accepted].min() == incumbent.threshold
    np.testing.assert_array_equal(history.accepted, history.rows[accepted])
    # informative: it lends to repayers more often than the population repays
    assert synthetic.y[history.accepted].mean() > synthetic.y.mean() + 0.05
    # seeded: the same seed builds the same incumbent, another seed another one
    again = build_history(synthetic, seed=3, n_history=1000, accept_fraction=0.3)
    np.testing.assert_array_equal(again.accepted, history.accepted)
    np.testing.assert_array_equal(again.incumbent.weights, incumbent.weights)
    other = build_history(synthetic, seed=4, n_history=1000, accept_fraction=0.3)
    assert not np.array_equal(other.rows, history.rows)


def test_biased_it_sees_a_quarter_of_the_columns_only(synthetic):
    """Columns it does not use cannot move its score."""
    incumbent = build_history(synthetic, seed=0, n_history=200, accept_fraction=0.5).incumbent
    unseen = np.setdiff1d(np.arange(synthetic.n_features), incumbent.features)
    X = synthetic.X[:50].copy()
    before = incumbent.score(X)
    X[:, unseen] += 10.0
    np.testing.assert_array_equal(incumbent.score(X), before)


def test_file_order_takes_the_history_from_the_first_rows(synthetic):
    history = build_history(synthetic, seed=0, n_history=400, accept_fraction=0.25, order="file")
    np.testing.assert_array_equal(history.rows, np.arange(400))
    assert len(history.accepted) == 100 and history.accepted.max() < 400
    # the replayed batches start after the history
    episode = Episode(steps=3, batch=10, order="file", start="incumbent", history=400)
    first = next(batches(synthetic, episode, np.random.default_rng(0), first_row=400))
    np.testing.assert_array_equal(first, np.arange(400, 410))


@pytest.mark.parametrize(
    ("n_history", "fraction", "message"),
    [(0, 0.3, "--history"), (10, 0.0, "--incumbent-accept"), (10, 1.5, "--incumbent-accept"),
     (3, 0.1, "0 loans")],
)  # fmt: skip
def test_bad_settings_are_refused(synthetic, n_history, fraction, message):
    with pytest.raises(ValueError, match=message):
        build_history(synthetic, 0, n_history, fraction)


def test_an_incumbent_episode_imports_the_book_and_reports_against_it(synthetic):
    baseline = Baseline(np.ones(len(synthetic.y), bool), 0.5)
    episode = Episode(steps=20, batch=16, seed=5, start="incumbent", history=300)
    client = AcceptClient()
    record = run_episode(client, synthetic, baseline, episode)

    history = build_history(synthetic, 5, 300, 0.3)
    ((X, y),) = client.imports  # one import, before any decide, of the accepted loans
    np.testing.assert_array_equal(X, synthetic.X[history.accepted])
    np.testing.assert_array_equal(y, synthetic.y[history.accepted])
    assert record["start"] == "incumbent" and record["history"] == 300
    assert record["incumbent_accept"] == 0.3
    assert record["history_loans"] == 90
    assert record["history_repaid"] == int(synthetic.y[history.accepted].sum())

    # the same batches as a cold episode (its own generators), scored by the same incumbent
    rows = np.concatenate(list(batches(synthetic, episode, np.random.default_rng(5))))
    lends = history.incumbent.accepts(synthetic.X[rows])
    policy = np.arange(len(rows)) % 2 == 1
    assert record["accept_rate_incumbent_rejects"] == pytest.approx(policy[~lends].mean())
    assert record["accept_rate_incumbent_accepts"] == pytest.approx(policy[lends].mean())
    assert record["incumbent_reward"] == float((lends * (2 * synthetic.y[rows] - 1)).sum())
    assert record["incumbent_accept_rate"] == pytest.approx(lends.mean())
    assert record["reward"] == float((policy * (2 * synthetic.y[rows] - 1)).sum())

    cold_client = AcceptClient()
    cold = run_episode(
        cold_client, synthetic, baseline, Episode(steps=20, batch=16, seed=5, history=300)
    )
    assert cold_client.imports == [] and cold["history_loans"] == 0 and cold["start"] == "cold"
    assert cold["incumbent_reward"] == record["incumbent_reward"]
    assert cold["regret_curve"] == record["regret_curve"]  # same batches, same scripted accepts


def test_an_unknown_start_is_refused(synthetic):
    baseline = Baseline(np.ones(len(synthetic.y), bool), 0.5)
    with pytest.raises(ValueError, match="start"):
        run_episode(AcceptClient(), synthetic, baseline, Episode(steps=1, start="warm"))
