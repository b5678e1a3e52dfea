"""The incumbent scorecard, its history, and the --start incumbent episode."""

from __future__ import annotations

import dataclasses
import math
from typing import Any

import numpy as np
import pytest

from service.policies import Decisions
from simulator.baseline import Baseline
from simulator.datasets import Dataset, load_dataset
from simulator.incumbent import SEGMENT_SHARE, build_history, fit_logistic
from simulator.protocol import Episode, batches, episode_history, run_episode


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


def test_a_segment_incumbent_lends_inside_its_segment_only(synthetic):
    """Steps 6 and 7: a column whose median splits the pool 25-75%; the scorecard fitted and
    lending there only, to its top F of the same N applicants."""
    plain = build_history(synthetic, seed=3, n_history=1000, accept_fraction=0.3)
    history = build_history(synthetic, seed=3, n_history=1000, accept_fraction=0.3, segment=True)
    segment = history.incumbent.segment
    assert plain.incumbent.segment is None and segment is not None
    column = synthetic.X[:, segment.column]
    assert segment.cut == float(np.median(column))
    low, high = SEGMENT_SHARE
    assert low <= (column <= segment.cut).mean() <= high
    # the same N applicants; it lends to round(F N_s) of those inside, by score
    np.testing.assert_array_equal(history.rows, plain.rows)
    inside = segment.contains(synthetic.X[history.rows])
    assert 0 < inside.sum() < 1000
    assert len(history.accepted) == math.floor(0.3 * inside.sum() + 0.5)
    assert segment.contains(synthetic.X[history.accepted]).all()
    scores = history.incumbent.score(synthetic.X[history.rows])
    granted = inside & np.isin(history.rows, history.accepted)
    assert scores[granted].min() == history.incumbent.threshold
    assert scores[granted].min() >= scores[inside & ~granted].max()
    # later: nobody outside the segment, however high the score
    X = synthetic.X[history.rows]
    outside_and_high = ~inside & (scores >= history.incumbent.threshold)
    assert outside_and_high.any() and not history.incumbent.accepts(X[outside_and_high]).any()
    np.testing.assert_array_equal(
        history.incumbent.accepts(X[inside]), scores[inside] >= history.incumbent.threshold
    )
    # the scorecard is fitted on the segment: another fit than the plain incumbent's
    assert not np.array_equal(history.incumbent.weights, plain.incumbent.weights)
    # seeded, its own generator: another seed, another column (for one of these seeds)
    again = build_history(synthetic, seed=3, n_history=1000, accept_fraction=0.3, segment=True)
    np.testing.assert_array_equal(again.accepted, history.accepted)
    columns = {
        build_history(synthetic, s, 200, 0.3, segment=True).incumbent.segment.column  # type: ignore[union-attr]
        for s in range(6)
    }
    assert len(columns) > 1


def test_a_book_without_a_segment_is_refused(synthetic):
    """No column splits it 25-75% (every column constant, or one value for 90% of rows)."""
    names = ["a", "b", "c"]
    flat = np.repeat(np.eye(1, 3, dtype=np.float32), 100, axis=0)
    skewed = flat.copy()
    skewed[:10, 1] = 1.0  # 90% of the rows at the median: a segment of all or of 10%
    for X in (flat, skewed):
        book = Dataset("book", X, synthetic.y[:100], names)
        with pytest.raises(ValueError, match="--incumbent-segment"):
            build_history(book, 0, 50, 0.3, segment=True)
    one = skewed.copy()
    one[75:, 2] = 1.0  # column c: 0 for 75% of the rows, its median: a segment of 75%, the bound
    book = Dataset("book", one, synthetic.y[:100], names)
    segment = build_history(book, 0, 50, 0.3, segment=True).incumbent.segment
    assert segment is not None and (segment.column, segment.cut) == (2, 0.0)


def test_in_file_order_the_segment_is_cut_on_the_history_rows(synthetic):
    """The pool is the file's first N rows, the lender's past: their median, not the book's."""
    history = build_history(synthetic, 0, 400, 0.3, order="file", segment=True)
    segment = history.incumbent.segment
    assert segment is not None
    column = synthetic.X[:, segment.column]
    assert segment.cut == float(np.median(column[:400])) != float(np.median(column))
    assert history.accepted.max() < 400 and segment.contains(synthetic.X[history.accepted]).all()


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


def test_a_segment_episode_reports_the_applicants_outside_the_segment(synthetic):
    baseline = Baseline(np.arange(len(synthetic.y)) % 3 == 0, 0.5)  # lends to every third row
    episode = Episode(steps=20, batch=16, seed=5, start="incumbent", history=300)
    segmented = dataclasses.replace(episode, incumbent_segment=True)
    client = AcceptClient()
    record = run_episode(client, synthetic, baseline, segmented)

    history = build_history(synthetic, 5, 300, 0.3, segment=True)
    segment = history.incumbent.segment
    ((X, _),) = client.imports
    np.testing.assert_array_equal(X, synthetic.X[history.accepted])
    rows = np.concatenate(list(batches(synthetic, episode, np.random.default_rng(5))))
    outside = ~segment.contains(synthetic.X[rows])  # type: ignore[union-attr]
    y, policy = synthetic.y[rows], np.arange(len(rows)) % 2 == 1
    assert record["incumbent_segment"] is True
    assert record["segment_column"] == segment.column  # type: ignore[union-attr]
    assert record["outside_segment_share"] == pytest.approx(outside.mean())
    assert record["outside_segment_accept_rate_pos"] == pytest.approx(
        policy[outside & (y == 1)].mean()
    )
    assert record["outside_segment_accept_rate_neg"] == pytest.approx(
        policy[outside & (y == 0)].mean()
    )
    assert record["outside_segment_reward"] == float((policy * (2 * y - 1))[outside].sum())
    third = rows % 3 == 0
    assert record["outside_segment_baseline_accept_rate_pos"] == pytest.approx(
        third[outside & (y == 1)].mean()
    )
    assert record["outside_segment_baseline_accept_rate_neg"] == pytest.approx(
        third[outside & (y == 0)].mean()
    )
    # the incumbent the record reports against is the segment's: nobody outside is its accept
    lends = history.incumbent.accepts(synthetic.X[rows])
    assert not lends[outside].any()
    assert record["incumbent_accept_rate"] == pytest.approx(lends.mean())

    plain = run_episode(AcceptClient(), synthetic, baseline, episode)
    assert plain["incumbent_segment"] is False and plain["segment_column"] is None
    assert plain["outside_segment_share"] is None and plain["outside_segment_reward"] is None


def test_an_unknown_start_is_refused(synthetic):
    baseline = Baseline(np.ones(len(synthetic.y), bool), 0.5)
    with pytest.raises(ValueError, match="start"):
        run_episode(AcceptClient(), synthetic, baseline, Episode(steps=1, start="warm"))


def test_a_history_given_to_the_episode_is_the_one_it_imports_and_reports_against(synthetic):
    """``run_episode(..., history=...)`` (the replay's controls path, which built it already)
    plays with that history instead of building its own: the episode's own history gives the
    same record, another history another import and other incumbent fields."""
    baseline = Baseline(np.ones(len(synthetic.y), bool), 0.5)
    episode = Episode(steps=20, batch=16, seed=5, start="incumbent", history=300)
    built = run_episode(AcceptClient(), synthetic, baseline, episode)
    given = run_episode(
        AcceptClient(), synthetic, baseline, episode, history=episode_history(synthetic, episode)
    )
    assert {k: v for k, v in given.items() if k != "wall_s"} == {
        k: v for k, v in built.items() if k != "wall_s"
    }
    other = build_history(synthetic, 5, 300, 0.6)
    client = AcceptClient()
    record = run_episode(client, synthetic, baseline, episode, history=other)
    ((X, _),) = client.imports
    np.testing.assert_array_equal(X, synthetic.X[other.accepted])
    assert record["history_loans"] == 180 != built["history_loans"]
    # every field reports against the given incumbent: as the episode that builds it itself
    wider = dataclasses.replace(episode, incumbent_accept=0.6)
    expected = run_episode(AcceptClient(), synthetic, baseline, wider)
    differ = {k for k in record if k != "wall_s" and record[k] != expected[k]}
    assert differ == {"incumbent_accept"}  # the episode's setting, which the record repeats
    assert record["incumbent_reward"] != built["incumbent_reward"]
