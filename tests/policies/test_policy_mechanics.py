"""The mechanics each policy's docstring claims, pinned exactly: what the PLOT clone trains on,
with which weights, and how the UCB policies' design matrices and bonuses are built."""

from __future__ import annotations

import copy

import numpy as np
import pytest
import torch
from policy_helpers import SMALL

from service.policies import PLOT, make_policy


def _labelled_plot(**params) -> tuple[PLOT, torch.Tensor]:
    """A PLOT policy with labelled data in two far-apart clusters, and two pseudo points near the
    first cluster only."""
    rng = np.random.default_rng(3)
    near = rng.normal(0.0, 0.3, (30, 2))
    far = rng.normal(6.0, 0.3, (30, 2))
    X = np.concatenate([near, far]).astype(np.float32)
    policy = PLOT(2, seed=2, **SMALL, clone_steps=15, **params)
    policy.learn(X, (rng.random(60) < 0.5).astype(np.int64))
    policy._n_decided = 500  # as if 500 applicants had been decided (theorem weights depend on t)
    return policy, torch.tensor([[0.1, 0.0], [-0.2, 0.1]])


@pytest.mark.parametrize(
    "params",
    [
        {"radius": 1.5, "weight_schedule": "theorem"},  # D_t(R) is the near cluster only
        {"radius": None, "weight": 5.0},  # all labelled rows, a constant W != 1
    ],
)
def test_clone_trains_on_the_focus_set_and_the_weighted_pseudo_points(params):
    """The clone is the base model trained on exactly D_t(R) plus the pseudo points, with weight
    1 on labelled rows and W_t on pseudo rows: replayed by hand, the weights agree bit for bit."""
    policy, pseudo_X = _labelled_plot(**params)
    reference = copy.deepcopy(policy)
    clone = policy._optimistic_clone(pseudo_X)

    buffer = reference._buffer
    rows, near, near_positive = reference._focus(pseudo_X)
    if params["radius"] is not None:
        assert rows.tolist() == list(range(30))  # the far cluster is outside R
    weights = reference._pseudo_weights(near, near_positive)
    assert bool((weights != 1).all())
    X = torch.cat([buffer.labelled_X, pseudo_X])
    y = torch.cat([buffer.labelled_y, torch.ones(2)])
    w = torch.cat([torch.ones(buffer.n), weights])
    expected = reference._model.clone()
    reference._trainer.fit(
        expected,
        X,
        y,
        np.concatenate([rows, [buffer.n, buffer.n + 1]]),
        reference.clone_steps,
        reference._rng,
        weight=w,
    )
    assert torch.equal(clone.theta, expected.theta)
    # and nothing staged stays behind in the buffer
    assert torch.equal(policy._buffer.weight[: policy._buffer.n + 2], torch.ones(62))


def test_clone_without_the_radius_would_differ():
    """The check above can fail: training on all labelled rows gives another clone."""
    policy, pseudo_X = _labelled_plot(radius=1.5)
    unfocused = copy.deepcopy(policy)
    unfocused.radius = None
    assert not torch.equal(
        policy._optimistic_clone(pseudo_X).theta, unfocused._optimistic_clone(pseudo_X).theta
    )


def _two_batches(algorithm: str, **params):
    rng = np.random.default_rng(0)
    X = rng.standard_normal((64, 3)).astype(np.float32)
    y = (X[:, 0] > 0).astype(np.int64)
    policy = make_policy(algorithm, 3, seed=1, **SMALL, **params)
    policy.decide(X[:32])
    return policy, X, y


def test_neuralucb_design_gains_each_outcome_at_the_weights_of_its_arrival():
    policy, X, y = _two_batches("neuralucb", nu=2.0, lam=1.0)
    z_before = policy.state_dict()["z_diag"]
    assert torch.equal(z_before, torch.ones_like(z_before))
    gradient_sq = policy._model.squared_gradient_sum(torch.from_numpy(X[:32])) / policy.hidden
    policy.learn(X[:32], y[:32])
    assert torch.allclose(policy.state_dict()["z_diag"], z_before + gradient_sq)
    # and decide uses it: the bonus on the logit is nu * sqrt(sum_k g_k^2 / Z_kk / hidden)
    decisions = policy.decide(X[32:])
    width = policy._model.logit_gradients_squared(
        torch.from_numpy(X[32:]), 1 / policy.state_dict()["z_diag"]
    )
    bonus = _logit(decisions.p_decide) - _logit(decisions.p_base)
    assert np.allclose(bonus, 2.0 * np.sqrt(width.numpy() / policy.hidden), atol=1e-4)


@pytest.mark.parametrize("alpha", [0.5, 3.0])
def test_neural_linucb_bonus_is_alpha_times_the_design_width(alpha):
    policy, X, y = _two_batches("neural_linucb", alpha=alpha, lam=1.0)
    policy.learn(X[:32], y[:32])
    design = policy.state_dict()["design"]
    assert not torch.equal(design, torch.eye(len(design), dtype=design.dtype))
    decisions = policy.decide(X[32:])
    phi = torch.cat(
        [
            policy._model.hidden_features(torch.from_numpy(X[32:])).double(),
            torch.ones(32, 1, dtype=torch.float64),
        ],
        1,
    )
    width = (phi * torch.linalg.solve(design, phi.T).T).sum(1).sqrt().numpy()
    bonus = _logit(decisions.p_decide) - _logit(decisions.p_base)
    assert bool((bonus > 0).all())
    assert np.allclose(bonus, alpha * width, atol=1e-4)


def _logit(p: np.ndarray) -> np.ndarray:
    return np.log(p) - np.log1p(-p)
