"""The protocol loop: regret accounting, delays, scenarios."""

from __future__ import annotations

from typing import Any

import numpy as np
import pytest

from service.policies import Decisions
from simulator.baseline import Baseline
from simulator.datasets import Dataset
from simulator.delays import DelayQueue
from simulator.no_repayer_start import keeps_lending, run_no_repayer_start
from simulator.protocol import Episode, run_episode
from simulator.xor_figure import run_trap


class ScriptedClient:
    """Accepts exactly the rows it is told to, and records the feedback it gets."""

    def __init__(self, accepts: list[list[bool]], pseudo: list[list[bool]] | None = None):
        self.accepts, self.pseudo, self.t = accepts, pseudo, 0
        self.feedback_log: list[tuple[int, list[Any]]] = []

    def decide(self, X: np.ndarray) -> tuple[list[Any], Decisions]:
        accept = np.array(self.accepts[self.t])
        pseudo = np.array(self.pseudo[self.t]) if self.pseudo else np.zeros(len(X), bool)
        ids = [(self.t, i) for i in range(len(X))]
        self.t += 1
        half = np.full(len(X), 0.5)
        return ids, Decisions(accept, half, half, accept & pseudo, pseudo)

    def feedback(self, ids: list[Any], X: np.ndarray, y: np.ndarray) -> None:
        self.feedback_log.append((self.t, list(ids)))


def tiny_dataset() -> Dataset:
    X = np.arange(8, dtype=np.float32).reshape(4, 2)
    return Dataset("tiny", X, np.array([1, 0, 1, 0]), ["a", "b"], mu=np.array([0.9, 0.2, 0.6, 0.5]))


def test_regret_accounting_by_hand():
    dataset = tiny_dataset()
    # baseline accepts rows 0 and 1 (right on 0, wrong on 1)
    baseline = Baseline(accept=np.array([True, True, False, False]), accuracy=0.75)
    schedule = [np.array([0, 1, 2]), np.array([3, 3, 0])]
    client = ScriptedClient(
        [[True, False, True], [True, False, False]],
        pseudo=[[False, False, True], [True, False, False]],
    )
    record = run_episode(client, dataset, baseline, Episode(steps=2, batch=3), schedule=schedule)
    # batch 1: rewards policy (+1, 0, +1), baseline (+1, -1, 0): regret 0 - 2 = -2
    # batch 2: rows 3, 3, 0: policy (-1, 0, 0), baseline (0, 0, +1): regret 1 - (-1) = 2
    assert record["regret_curve"] == [-2.0, 0.0]
    assert record["regret"] == 0.0
    assert record["reward"] == 1.0
    assert record["regret_paper_units"] == 0.0
    assert record["accept_rate"] == pytest.approx(3 / 6)
    # pseudo-regret: sum max(0, 2mu-1) - a (2mu-1); 2mu-1 = (0.8, -0.6, 0.2, 0.0)
    # batch 1: (0.8 - 0.8) + (0 - 0) + (0.2 - 0.2) = 0; batch 2: (0 - 0) + 0 + (0.8 - 0) = 0.8
    assert record["pseudo_regret"] == pytest.approx(0.8)
    # pseudo-labelled: row 2 (y=1) accepted; row 3 (y=0) accepted
    assert (record["pseudo_labelled_pos"], record["pseudo_labelled_neg"]) == (1, 1)
    assert record["pseudo_accept_rate_pos"] == 1.0 == record["pseudo_accept_rate_neg"]
    # delay 0: batch 1's two accepted outcomes arrive before batch 2 is decided
    assert client.feedback_log == [(1, [(0, 0), (0, 2)])] or client.feedback_log == [
        (1, [(0, 2), (0, 0)])
    ]


def test_fixed_delay_releases_k_batches_later():
    queue = DelayQueue("fixed:2", np.random.default_rng(0))
    queue.push(0, ["a", "b"])
    assert queue.pop_due(1) == [] and queue.pop_due(2) == []
    assert sorted(queue.pop_due(3)) == ["a", "b"]
    assert len(queue) == 0


def test_geometric_delay_has_the_asked_mean_and_shuffles():
    queue = DelayQueue("geometric:5", np.random.default_rng(0))
    queue.push(0, list(range(20_000)))
    waits = []
    for t in range(1, 200):
        due = queue.pop_due(t)
        waits += [t - 1] * len(due)
    assert np.mean(waits) == pytest.approx(5, rel=0.05)
    shuffled = DelayQueue("0", np.random.default_rng(0))
    shuffled.push(0, list(range(50)))
    assert sorted(released := shuffled.pop_due(1)) == list(range(50)) and released != sorted(
        released
    )


@pytest.mark.parametrize("spec", ["1", "fixed:", "fixed:1.5", "geometric:-1", "poisson:3"])
def test_bad_delay_specs_are_refused(spec):
    with pytest.raises(ValueError):
        DelayQueue(spec, np.random.default_rng(0))


@pytest.mark.parametrize("seed", range(5))
def test_plot_escapes_the_trap_that_holds_greedy(seed):
    """XOR, and the first three batches come from the defaulting clusters only (see
    simulator/xor_figure.py). Greedy accepts batch 1 whole, learns "everyone defaults" and
    never lends again; PLOT's pseudo-labels make it lend to the repayers and learn."""
    _, _, _, greedy_rate = run_trap("greedy", seed, batches=45, steps=50)
    plot_record, _, _, plot_rate = run_trap("plot", seed, batches=45, steps=50)
    assert greedy_rate == 0.0
    assert plot_rate > 0.8
    assert plot_record["pseudo_labelled_pos"] > 0


@pytest.mark.parametrize("seed", range(5))
def test_plot_keeps_lending_after_a_first_batch_with_no_repayer(seed):
    """With the plain margin, a first batch of defaulters makes the screen sure that everyone
    defaults: no reject is within the margin, and PLOT hardly lends again (the stall of
    docs/RESULTS.md, rounds 10 and 11). The default's margin, on Laplace's rule, cannot be
    closed by 32 labels: PLOT goes on pseudo-labelling, lending and learning who repays."""
    plain_loans, plain_rate = run_no_repayer_start("plot", seed, steps=50, margin_laplace=False)
    loans, rate = run_no_repayer_start("plot", seed, steps=50)
    assert plain_loans <= 1 and plain_rate == 0.0
    assert keeps_lending(loans, rate)
