"""Behaviour every policy promises, and PLOT's definition (paper, Algorithm 1)."""

from __future__ import annotations

import copy
import warnings

import numpy as np
import pytest
import torch
from policy_helpers import SMALL, SMALL_BY_ALGORITHM, play_batches

from service.policies import (
    ALGORITHMS,
    PEERS,
    PLOT,
    POLICIES,
    Decisions,
    limit_exploration,
    make_policy,
)
from service.policies.egreedy import EpsilonGreedy


def play(policy, X, y, batches: int, batch: int = 16, seed: int = 0) -> list[Decisions]:
    """Decide i.i.d. batches and teach the policy the labels of the accepted rows."""
    return [decisions for _, decisions in play_batches(policy, X, y, batches, batch, seed)]


@pytest.mark.parametrize("algorithm", sorted(POLICIES))
def test_first_batch_is_accepted_whole(algorithm, two_blobs):
    X, _ = two_blobs
    policy = make_policy(algorithm, 3, **SMALL_BY_ALGORITHM[algorithm])
    decisions = policy.decide(X[:20])
    assert decisions.accept.all() and len(decisions) == 20
    assert policy.model_version == 0  # nothing to train on yet


@pytest.mark.parametrize("algorithm", sorted(POLICIES))
def test_same_seed_same_decisions(algorithm, two_blobs):
    X, y = two_blobs
    runs = [
        play(make_policy(algorithm, 3, seed=s, **SMALL_BY_ALGORITHM[algorithm]), X, y, 8)
        for s in (4, 4, 5)
    ]
    same = [np.array_equal(a.p_decide, b.p_decide) for a, b in zip(runs[0], runs[1], strict=True)]
    other = [np.array_equal(a.p_decide, b.p_decide) for a, b in zip(runs[0], runs[2], strict=True)]
    assert all(same)
    assert not all(other[1:])  # another seed: other weights, other decisions


@pytest.mark.parametrize("algorithm", sorted(POLICIES))
def test_learning_moves_the_model(algorithm, two_blobs):
    X, y = two_blobs
    policy = make_policy(algorithm, 3, **SMALL_BY_ALGORITHM[algorithm])
    play(policy, X, y, 6)
    assert policy.model_version == 5  # trained once per batch after the first
    before = policy.predict_proba(X[:50])
    policy.learn(X[:50], y[:50])
    policy.decide(X[:4])
    assert not np.allclose(before, policy.predict_proba(X[:50]))


# (method, the cell poisoned and with what, labels, the refusal's words)
BAD_CALLS = {
    "decide, a NaN": ("decide", (2, 1, float("nan")), None, "not a finite float32"),
    "decide, beyond float32": ("decide", (3, 0, 1e39), None, "not a finite float32"),
    "learn, an infinity": ("learn", (0, 0, float("inf")), [1, 0, 1, 0], "not a finite float32"),
    "learn, one label for four rows": ("learn", None, [1], "4 rows but 1 labels"),
    "learn, a label of 2": ("learn", None, [1, 0, 2, 0], "must be 0 or 1"),
    "learn, a label of 0.5": ("learn", None, [1, 0.5, 1, 0], "must be 0 or 1"),
    "learn, a NaN label": ("learn", None, [1, 0, float("nan"), 0], "must be 0 or 1"),
    "learn, a label beyond float32": ("learn", None, [1, 0, 1e39, 0], "must be 0 or 1"),
    "restore, a NaN": ("restore_labelled", (1, 2, float("nan")), [1, 0, 1, 0], "not a finite"),
    "restore, a label of 2": ("restore_labelled", None, [2, 0, 1, 0], "must be 0 or 1"),
}
# every algorithm, and PLOT with the options whose learn keeps state of its own
REFUSING = {name: SMALL_BY_ALGORITHM.get(name, {}) for name in ALGORITHMS} | {
    "plot:loss_budget": {**SMALL_BY_ALGORITHM["plot"], "loss_budget": 0.1},
    "plot:l2_candidates": {**SMALL_BY_ALGORITHM["plot"], "l2_candidates": 2},
}


def same_state(a, b) -> bool:
    """Whether two checkpoints (``state_dict``) hold the same values."""
    if isinstance(a, dict):
        return a.keys() == b.keys() and all(same_state(a[k], b[k]) for k in a)
    if isinstance(a, list | tuple):
        return len(a) == len(b) and all(same_state(x, z) for x, z in zip(a, b, strict=True))
    if isinstance(a, torch.Tensor):
        return torch.equal(a, b)
    return bool(np.all(a == b)) if isinstance(a, np.ndarray) else a == b


# the vw_* policies have no checkpoint to restore rows into
REFUSALS = [
    (spec, case)
    for spec in sorted(REFUSING)
    for case in sorted(BAD_CALLS)
    if not (BAD_CALLS[case][0] == "restore_labelled" and spec in PEERS)
]


@pytest.mark.parametrize(("spec", "case"), REFUSALS)
def test_a_bad_row_or_label_is_refused_and_changes_nothing(spec, case, two_blobs):
    """In process as over the API: a number that is not finite in float32, or labels that are
    not one 0 or 1 per row, raise a ValueError saying so, and the policy's state is its twin's
    that never got the call, as are its later decisions (one NaN learnt would make every later
    fit NaN; one label would be spread over a batch). The ValueError is all it says: no
    RuntimeWarning of an overflow beside it."""
    X, y = two_blobs
    algorithm = spec.split(":")[0]
    method, poison, labels, message = BAD_CALLS[case]
    twin, policy = (make_policy(algorithm, 3, seed=3, **REFUSING[spec]) for _ in "ab")
    for p in (twin, policy):
        play(p, X, y, 3)
    rows = X[:4].astype(np.float64)
    if poison is not None:
        row, column, value = poison
        rows[row, column] = value
    with pytest.raises(ValueError, match=message), warnings.catch_warnings():
        warnings.simplefilter("error", RuntimeWarning)
        if method == "decide":
            policy.decide(rows)
        else:
            getattr(policy, method)(rows, labels)
    if algorithm not in PEERS:
        assert same_state(policy.state_dict(), twin.state_dict())
        assert policy._buffer.n == twin._buffer.n
    after, expected = play(policy, X, y, 2, seed=1), play(twin, X, y, 2, seed=1)
    assert all(np.array_equal(a.p_decide, b.p_decide) for a, b in zip(after, expected, strict=True))


def test_rows_of_any_layout_are_read_as_their_values(two_blobs):
    """A reversed view (negative strides), a read-only array and a float64 copy decide as the
    plain float32 rows do, for the MLP policies and VW's alike."""
    X, y = two_blobs
    rows = np.ascontiguousarray(X[:8][::-1])
    frozen = rows.copy()
    frozen.flags.writeable = False
    for algorithm in ("plot", "vw_squarecb"):
        layouts = {
            "plain": rows,
            "reversed view": X[:8][::-1],
            "read-only": frozen,
            "float64": rows.astype(np.float64),
        }
        decided = {}
        for layout, given in layouts.items():
            policy = make_policy(algorithm, 3, seed=3, **REFUSING[algorithm])
            play(policy, X, y, 2)
            decided[layout] = policy.decide(given).p_decide
        assert all(np.array_equal(p, decided["plain"]) for p in decided.values()), algorithm


@pytest.mark.parametrize("margin", [None, 0.5])
def test_pseudo_set_is_coin_and_base_rejects(margin, two_blobs):
    """Coin-selected base rejects, within ``margin`` of the boundary in logit space if set."""
    X, y = two_blobs
    policy = PLOT(3, epsilon=0.3, margin=margin, seed=2, **SMALL, clone_steps=20)
    play(policy, X, y, 3)
    rng = np.random.default_rng(11)
    for _ in range(5):
        batch = X[rng.integers(0, len(X), 32)]
        # replay the policy's own steps on a copy: base training, then the coin
        twin = copy.deepcopy(policy)
        twin._trainer.fit(
            twin._model, twin._buffer.X, twin._buffer.y, twin._buffer.rows(), twin.steps, twin._rng
        )
        logits = twin._model.logits(torch.from_numpy(batch)).numpy()
        base_rejects = logits < 0
        within = np.ones(32, bool) if margin is None else logits >= -margin
        coin = twin._rng.random(32) < 0.3
        decisions = policy.decide(batch)
        np.testing.assert_array_equal(decisions.pseudo_labelled, coin & base_rejects & within)
        if margin is not None:
            assert (base_rejects & ~within).any()  # the margin left some rejects out
        np.testing.assert_array_equal(decisions.p_base < 0.5, base_rejects)
        accepted = np.flatnonzero(decisions.accept)
        policy.learn(batch[accepted], (batch[accepted, 0] > 0).astype(int))


@pytest.mark.parametrize("epsilon", [0.0, 1.0])
def test_pseudo_set_at_the_extremes(epsilon, two_blobs):
    X, y = two_blobs
    policy = PLOT(3, epsilon=epsilon, margin=None, seed=1, **SMALL, clone_steps=20)
    for decisions in play(policy, X, y, 6)[1:]:
        expected = (decisions.p_base < 0.5) if epsilon == 1 else np.zeros(len(decisions), bool)
        np.testing.assert_array_equal(decisions.pseudo_labelled, expected)
        if epsilon == 0:  # no pseudo point: the clone is the base model
            np.testing.assert_array_equal(decisions.p_decide, decisions.p_base)


def test_selected_mode_lets_the_clone_decide_only_pseudo_points(two_blobs):
    X, y = two_blobs
    policy = PLOT(3, epsilon=0.5, decide_with="selected", seed=3, **SMALL, clone_steps=40)
    history = play(policy, X, y, 8)[1:]
    for decisions in history:
        others = ~decisions.pseudo_labelled
        np.testing.assert_array_equal(decisions.p_decide[others], decisions.p_base[others])
        np.testing.assert_array_equal(decisions.accept[others], decisions.p_base[others] >= 0.5)
    assert any(d.pseudo_labelled.any() for d in history)


def test_band_mode_lets_the_clone_decide_only_the_rejects_within_the_margin(two_blobs):
    """decide_with="band": the clone decides the pseudo points and the base rejects whose screen
    logit is within the margin; base accepts and the rejects beyond it keep the base model's.
    (The plain margin, so that the band is read off the screen's logits.)"""
    X, y = two_blobs
    margin = 1.0
    policy = PLOT(
        3, epsilon=0.5, decide_with="band", margin=margin, margin_laplace=False, seed=3,
        **SMALL, clone_steps=40,
    )  # fmt: skip
    rng = np.random.default_rng(0)
    spilled = held_back = 0
    for t in range(10):
        rows = rng.integers(0, len(X), size=32)
        decisions = policy.decide(X[rows])
        if t:
            batch = torch.from_numpy(X[rows])
            screen = policy._screen.logits(batch).numpy()
            clone = torch.sigmoid(policy._optimistic_model.logits(batch)).numpy()
            band = (decisions.p_base < 0.5) & (screen >= -margin)
            clone_decides = decisions.pseudo_labelled | band
            others = ~clone_decides
            np.testing.assert_array_equal(decisions.p_decide[others], decisions.p_base[others])
            np.testing.assert_allclose(decisions.p_decide[clone_decides], clone[clone_decides])
            if decisions.pseudo_labelled.any():
                lifted = band & ~decisions.pseudo_labelled
                spilled += int((decisions.p_decide[lifted] != decisions.p_base[lifted]).sum())
                held_back += int((others & (decisions.p_base < 0.5)).sum())
        accepted = rows[decisions.accept]
        policy.learn(X[accepted], y[accepted])
    # the clone decided plausible rejects that were not pseudo points; the margin held some back
    assert spilled > 0 and held_back > 0


def test_optimism_raises_pseudo_points(two_blobs):
    """The clone, trained to call the pseudo points positive, rates them higher than the base."""
    X, y = two_blobs
    policy = PLOT(3, epsilon=1.0, seed=0, **SMALL, clone_steps=200)
    history = play(policy, X, y, 6)[1:]
    lifted = np.concatenate(
        [d.p_decide[d.pseudo_labelled] - d.p_base[d.pseudo_labelled] for d in history]
    )
    assert len(lifted) > 10 and np.mean(lifted) > 0.05


def test_restored_policy_decides_like_the_original(two_blobs):
    X, y = two_blobs
    for algorithm in sorted(POLICIES):
        params = SMALL_BY_ALGORITHM[algorithm]
        original = make_policy(algorithm, 3, seed=9, **params)
        play(original, X[:200], y[:200], 3)
        restored = make_policy(algorithm, 3, seed=0, **params)
        restored.load_state_dict(copy.deepcopy(original.state_dict()))
        # the buffer is data: put it back as a server rebuilding from its database would
        restored.restore_labelled(original._buffer.labelled_X, original._buffer.labelled_y)
        late_X, late_y = X[200:210], y[200:210]
        for policy in (original, restored):
            policy.learn(late_X, late_y)  # an outcome that arrived after the checkpoint
        a, b = original.decide(X[300:332]), restored.decide(X[300:332])
        np.testing.assert_array_equal(a.p_decide, b.p_decide, err_msg=algorithm)
        np.testing.assert_array_equal(a.accept, b.accept, err_msg=algorithm)


def test_labelled_mean_is_the_mean_of_every_row_learnt_or_restored(two_blobs):
    """The rejection reasons' reference: kept as running sums, it must stay the plain mean
    whichever way the rows came in (learnt in batches, or restored after a restart)."""
    X, y = two_blobs
    params = SMALL_BY_ALGORITHM["greedy"]
    learnt = make_policy("greedy", 3, seed=0, **params)
    np.testing.assert_array_equal(learnt.labelled_mean(), np.zeros(3, np.float32))
    learnt.learn(X[:50], y[:50])
    learnt.learn(X[50:80], y[50:80])
    restored = make_policy("greedy", 3, seed=0, **params)
    restored.restore_labelled(X[:50], y[:50])
    restored.learn(X[50:80], y[50:80])
    for policy in (learnt, restored):
        np.testing.assert_allclose(policy.labelled_mean(), X[:80].mean(axis=0), rtol=1e-6)


def test_epsilon_schedule():
    linear = EpsilonGreedy(2, epsilon_start=0.2, epsilon_end=0.001, horizon=2000)
    assert linear.epsilon(0) == pytest.approx(0.2)
    assert linear.epsilon(1000) == pytest.approx(0.1005)
    assert linear.epsilon(2000) == pytest.approx(0.001) == linear.epsilon(5000)
    exponential = EpsilonGreedy(
        2, epsilon_start=0.2, epsilon_end=0.002, horizon=100, schedule="exponential"
    )
    assert exponential.epsilon(50) == pytest.approx(0.02)


def test_egreedy_explores_only_its_rejects(two_blobs):
    X, y = two_blobs
    policy = EpsilonGreedy(3, epsilon_start=0.5, epsilon_end=0.5, **SMALL)
    history = play(policy, X, y, 12)[1:]
    explored = np.concatenate([d.exploratory for d in history])
    base_rejects = np.concatenate([d.p_base < 0.5 for d in history])
    assert (explored <= base_rejects).all()
    assert 0.3 < explored.sum() / base_rejects.sum() < 0.7


def test_limit_exploration_keeps_the_most_promising():
    decisions = Decisions(
        accept=np.array([True, True, True, True, False]),
        p_base=np.array([0.9, 0.2, 0.3, 0.1, 0.1]),
        p_decide=np.array([0.9, 0.6, 0.8, 0.7, 0.2]),
        exploratory=np.array([False, True, True, True, False]),
        pseudo_labelled=np.zeros(5, bool),
    )
    limited = limit_exploration(decisions, 1)
    assert limited.accept.tolist() == [True, False, True, False, False]
    assert limited.exploratory.tolist() == [False, False, True, False, False]
    assert limit_exploration(decisions, None) is decisions


def test_unknown_parameters_are_refused():
    with pytest.raises(ValueError, match="epsilonn"):
        make_policy("plot", 3, epsilonn=0.1)
    with pytest.raises(ValueError, match="unknown algorithm"):
        make_policy("oracle", 3)


def test_focus_radius_keeps_only_labelled_points_near_a_pseudo_point():
    policy = PLOT(2, radius=1.0, weight_schedule="theorem", tau=0.5, delta=0.1)
    X = np.array([[0, 0], [0.5, 0], [3, 3], [3.2, 3], [10, 10]], np.float32)
    policy.learn(X, np.array([1, 0, 1, 1, 0]))
    rows, near, near_positive = policy._focus(torch.tensor([[0.0, 0.2], [3.0, 2.9]]))
    assert rows.tolist() == [0, 1, 2, 3]  # (10, 10) is farther than R from both
    assert near.tolist() == [2, 2] and near_positive.tolist() == [1, 2]


def test_theorem_weight_schedule():
    policy = PLOT(2, weight_schedule="theorem", tau=0.5, delta=0.1)
    policy._n_decided = 100
    mu_tau = 1 / (1 + np.exp(-0.5))
    floor = 4 * np.sqrt(100 * np.log(6 * 100**2 * np.log(100) / 0.1))
    near, positives = torch.tensor([10.0, 1e6]), torch.tensor([5.0, 0.0])
    weights = policy._pseudo_weights(near, positives)
    balance = ((mu_tau / 2 + 0.25) * 1e6 - 0) / (0.75 - mu_tau / 2)
    assert weights[0].item() == pytest.approx(floor, rel=1e-5)  # the floor wins
    assert weights[1].item() == pytest.approx(balance, rel=1e-5)  # the balance term wins


def test_weighted_pseudo_labels_pull_harder(two_blobs):
    """A larger W lifts the clone's probability on the pseudo points more."""
    X, y = two_blobs
    lifts = []
    for weight in (1.0, 20.0):
        policy = PLOT(3, epsilon=1.0, weight=weight, seed=5, **SMALL, clone_steps=50)
        history = play(policy, X, y, 5)[1:]
        lifts.append(
            np.mean(
                np.concatenate(
                    [d.p_decide[d.pseudo_labelled] - d.p_base[d.pseudo_labelled] for d in history]
                )
            )
        )
    assert lifts[1] > lifts[0] + 0.05


def test_labelled_rows_keep_weight_one_after_pseudo_points_were_staged():
    """Pseudo points are staged in the rows past the labelled ones; outcomes that later land in
    those rows must not inherit the pseudo weight."""
    policy = PLOT(3, epsilon=1.0, weight=50.0, seed=0, **SMALL, clone_steps=5)
    rng = np.random.default_rng(0)
    for _ in range(4):
        X = rng.standard_normal((16, 3)).astype(np.float32)
        decisions = policy.decide(X)
        policy.learn(X[decisions.accept], np.zeros(decisions.accept.sum()))  # all default
        staged = decisions.pseudo_labelled.sum()
    buffer = policy._buffer
    assert buffer.n > 16 and staged > 0
    assert torch.equal(buffer.weight[: buffer.n], torch.ones(buffer.n))
