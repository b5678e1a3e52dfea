"""The Vowpal Wabbit baselines (vw_squarecb, vw_epsilon), with real VW on small data.

Needs the ``[peers]`` extra (vowpalwabbit==9.11.9), which the dev install brings: a missing
package fails here on purpose rather than skipping.
"""

from __future__ import annotations

import doctest
import importlib
import json
from pathlib import Path

import numpy as np
import pytest
import vowpalwabbit  # noqa: F401 - fail loudly when the [peers] extra is missing
from policy_helpers import play_batches

from service.policies import ALGORITHMS, PEERS, POLICIES, Policy, make_policy
from simulator import experiment


class RecordingVW:
    """Stands in front of a policy's VW workspace and keeps the text of every update."""

    def __init__(self, vw):
        self.vw = vw
        self.updates: list[list[str]] = []

    def learn(self, lines):
        self.updates.append(list(lines))
        return self.vw.learn(lines)

    def __getattr__(self, name):
        return getattr(self.vw, name)


def labelled_action(lines):
    """``(action, cost, propensity, line)`` of one update; ``line``: which action line has it."""
    (line,) = [i for i, text in enumerate(lines[1:]) if not text.startswith("|")]
    action, cost, propensity = lines[1 + line].split()[0].split(":")
    return int(action), float(cost), float(propensity), line


@pytest.mark.parametrize("algorithm", sorted(PEERS))
def test_registered_for_the_simulator_not_the_server(algorithm):
    assert algorithm in ALGORITHMS and algorithm not in POLICIES
    policy = make_policy(algorithm, 3, seed=1)
    assert isinstance(policy, Policy) and policy.hyper_parameters()["seed"] == 1
    assert "--random_seed 1" in policy.vw_arguments()
    with pytest.raises(ValueError, match="unknown parameter"):
        make_policy(algorithm, 3, hidden=8)  # an MLP knob means nothing to VW
    with pytest.raises(NotImplementedError, match="cannot checkpoint"):
        policy.state_dict()


def test_squarecb_learns_a_separable_problem(two_blobs):
    X, y = two_blobs
    policy = make_policy("vw_squarecb", 3, seed=0)
    history = play_batches(policy, X, y, 40, batch=32)
    rows = np.concatenate([r for r, _ in history[-15:]])
    accept = np.concatenate([d.accept for _, d in history[-15:]])
    rate_pos, rate_neg = accept[y[rows] == 1].mean(), accept[y[rows] == 0].mean()
    assert rate_pos > 0.9 and rate_neg < 0.2, (rate_pos, rate_neg)
    p = policy.predict_proba(X)
    assert ((p >= 0.5) == (y == 1)).mean() > 0.9  # VW's greedy estimate separates them too


@pytest.mark.parametrize("algorithm", sorted(PEERS))
def test_seeded_runs_are_reproducible_bit_for_bit(algorithm, two_blobs):
    X, y = two_blobs
    runs = [play_batches(make_policy(algorithm, 3, seed=s), X, y, 12, batch=32) for s in (4, 4, 5)]
    for (_, a), (_, b) in zip(runs[0], runs[1], strict=True):
        for field in ("accept", "p_base", "p_decide", "exploratory"):
            np.testing.assert_array_equal(getattr(a, field), getattr(b, field))
    accepts = [np.concatenate([d.accept for _, d in run]) for run in runs]
    assert not np.array_equal(accepts[0], accepts[2])  # another seed, other coin draws


@pytest.mark.parametrize("algorithm", sorted(PEERS))
def test_propensities_are_the_pmf_at_decision_and_rejects_never_produce_labels(
    algorithm, two_blobs
):
    X, y = two_blobs
    policy = make_policy(algorithm, 3, seed=2)
    policy._vw = recorder = RecordingVW(policy._vw)
    rng = np.random.default_rng(3)
    expected_rejects, expected_accepts, outcomes = [], [], []
    late: list[tuple[np.ndarray, np.ndarray]] = []
    for t in range(15):
        rows = rng.integers(0, len(X), size=32)
        before = len(recorder.updates)
        decisions = policy.decide(X[rows])
        assert ((decisions.p_decide > 0) & (decisions.p_decide <= 1)).all()
        if t > 0:  # exploratory: accepted although VW's greedy action (the likelier) is reject
            greedy_rejects = decisions.p_base < 0.5
            np.testing.assert_array_equal(greedy_rejects, decisions.p_decide < 0.5)
            np.testing.assert_array_equal(decisions.exploratory, decisions.accept & greedy_rejects)
        # a reject is learnt at once, with cost 0 and its own propensity: no label involved
        rejects = [(0.0, 1 - p) for p in decisions.p_decide[~decisions.accept]]
        assert len(recorder.updates) - before == len(rejects)
        expected_rejects += rejects
        expected_accepts += list(decisions.p_decide[decisions.accept])
        accepted = rows[decisions.accept]
        # outcomes arrive late and out of order: every other batch, newest batch first
        late.append((X[accepted], y[accepted]))
        if t % 2 == 1 or t == 0:
            for Xa, ya in reversed(late):
                policy.learn(Xa, ya)
                outcomes += list(ya)
            late = []
    for Xa, ya in late:
        policy.learn(Xa, ya)
        outcomes += list(ya)
    labelled = [labelled_action(lines) for lines in recorder.updates]
    rejects = [(c, p) for a, c, p, line in labelled if a == 1]
    accepts = [(c, p) for a, c, p, line in labelled if a == 0]
    assert all(line == a for a, _, _, line in labelled)  # the label sits on its action's line
    assert all(c == 0.0 for c, _ in rejects) and len(rejects) == len(expected_rejects)
    np.testing.assert_allclose([p for _, p in rejects], [p for _, p in expected_rejects])
    assert len(accepts) == len(outcomes) == policy.n_labelled > 0 and policy.n_pending == 0
    assert sorted(c for c, _ in accepts) == sorted(-1.0 if o else 1.0 for o in outcomes)
    # each accept is learnt with the probability its own row was accepted with
    np.testing.assert_allclose(sorted(p for _, p in accepts), sorted(expected_accepts), rtol=1e-12)
    assert all(0 < p <= 1 for _, p in accepts + rejects)
    assert any(p < 1 for _, p in accepts)  # past the cold start, accepts are drawn


def test_pending_propensity_follows_the_row_not_the_arrival_order():
    policy = make_policy("vw_squarecb", 2, seed=0)
    policy._vw = recorder = RecordingVW(policy._vw)
    X = np.array([[1.0, 0.0], [-1.0, 0.0]], dtype=np.float32)
    policy.decide(X)
    policy.learn(X, np.array([1, 0]))
    rows = np.array([[0.3, 0.2], [0.2, -0.3]], dtype=np.float32)
    decisions = policy.decide(np.repeat(rows, 20, axis=0))
    accepted = np.flatnonzero(decisions.accept)
    first = {tuple(np.repeat(rows, 20, axis=0)[i]): decisions.p_decide[i] for i in accepted}
    assert len(first) == 2, "both rows should be accepted at least once"
    recorder.updates.clear()
    for key in reversed(list(first)):
        policy.learn(np.array([key], np.float32), np.array([1]))
        _, _, propensity, _ = labelled_action(recorder.updates[-1])
        assert propensity == pytest.approx(first[key], rel=1e-12)


def test_a_row_decided_with_minus_zero_is_learnt_with_its_propensity_at_zero():
    """``-0.0`` and ``0.0`` are one applicant: the outcome of a row decided with one and
    reported with the other finds the row's pending propensity."""
    policy = make_policy("vw_squarecb", 2, seed=0)
    policy.decide(np.array([[-0.0, 1.0]], np.float32))  # the cold start accepts it
    assert policy.n_pending == 1
    policy.learn(np.array([[0.0, 1.0]], np.float32), np.array([1]))
    assert policy.n_pending == 0


def test_rows_never_decided_are_learnt_as_logged_for_certain():
    """An imported loan book or an incumbent's history: propensity 1, and no cold start."""
    policy = make_policy("vw_epsilon", 2, seed=0)
    policy._vw = recorder = RecordingVW(policy._vw)
    X = np.array([[1.0, 0.0], [-1.0, 0.0]], dtype=np.float32)
    policy.learn(X, np.array([1, 0]))
    assert [labelled_action(u)[:3] for u in recorder.updates] == [(0, -1.0, 1.0), (0, 1.0, 1.0)]
    decisions = policy.decide(X)
    assert decisions.p_decide[0] > 0.5 > decisions.p_decide[1]  # decided by VW, not accept-all


@pytest.mark.parametrize("name", ["vw_base", "vw_squarecb", "vw_epsilon"])
def test_docstring_examples_run(name):
    module = importlib.import_module(f"service.policies.{name}")
    failures, attempted = doctest.testmod(module, raise_on_error=False, verbose=False)
    assert failures == 0 and (attempted > 0 or name == "vw_base")


def test_the_server_refuses_them_at_creation(tmp_path):
    from fastapi.testclient import TestClient

    from service.core.config import Settings
    from service.main import create_app

    settings = Settings(database_url=f"sqlite:///{tmp_path / 'plot.db'}")
    with TestClient(create_app(settings)) as client:
        for algorithm in sorted(PEERS):
            body = {"name": algorithm, "algorithm": algorithm, "features": 3}
            answer = client.post("/v1/policies", json=body)
            assert answer.status_code == 422, answer.text
            assert "algorithm" in answer.text
        assert client.get("/v1/policies").json()["policies"] == []


def test_experiment_runs_them_beside_the_projects_policies(tmp_path: Path):
    out = tmp_path / "x"
    experiment.main(
        ["--datasets", "xor", "--policies", "plot,greedy,vw_squarecb", "--seeds", "2",
         "--steps", "15", "--baseline-steps", "300", "--workers", "1", "--out", str(out)]
    )  # fmt: skip
    records = [json.loads(line) for line in (out / "results.jsonl").read_text().splitlines()]
    assert sorted((r["policy"], r["seed"]) for r in records) == [
        (p, s) for p in ("greedy", "plot", "vw_squarecb") for s in (0, 1)
    ]
    vw = [r for r in records if r["policy"] == "vw_squarecb"]
    assert all(r["steps"] == 15 and 0 < r["accept_rate"] < 1 for r in vw)
    assert "vw_squarecb" in (out / "summary.md").read_text()
