"""The mechanics each policy's docstring claims, pinned exactly: what the PLOT clone trains on,
with which weights, and how the UCB policies' design matrices and bonuses are built."""

from __future__ import annotations

import copy
import io
import math
import tracemalloc

import numpy as np
import pytest
import torch
from policy_helpers import SMALL

from service.policies import PLOT, make_policy
from service.policies.errors import ParameterError
from service.policies.network import MLP
from service.policies.trainer import OPTIMIZERS, Trainer, _minibatch_indices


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
    phi = _hidden_and_constant(policy._model, torch.from_numpy(X[32:]))
    width = (phi * torch.linalg.solve(design, phi.T).T).sum(1).sqrt().numpy()
    bonus = _logit(decisions.p_decide) - _logit(decisions.p_base)
    assert bool((bonus > 0).all())
    assert np.allclose(bonus, alpha * width, atol=1e-4)
    # and the design is the float64 sum of the learnt rows' features, bit for bit
    policy.learn(X[32:], y[32:])
    assert torch.equal(policy.state_dict()["design"], design + phi.T @ phi)


def _hidden_and_constant(network: MLP, X: torch.Tensor) -> torch.Tensor:
    """The UCB designs' features ``[relu(W1^T x + b1), 1]`` in float64, written out here as
    the reference the designs are checked against."""
    ones = torch.ones(len(X), 1, dtype=torch.float64)
    return torch.cat([network.hidden_features(X).double(), ones], 1)


def _logit(p: np.ndarray) -> np.ndarray:
    return np.log(p) - np.log1p(-p)


# -- round 2's parameters: each test fails if its parameter is ignored -----------------------


def test_trainer_prior_is_an_l2_of_lambda_over_the_rows_trained_on():
    """``prior=lambda`` on ``n`` rows is the constant L2 ``weight_decay + lambda / n``, bit for
    bit, and not the constant one alone."""
    rng = np.random.default_rng(0)
    X = torch.from_numpy(rng.standard_normal((80, 2)).astype(np.float32))
    y = (X[:, 0] > 0).float()
    rows = np.arange(50)
    fitted = {}
    for name, trainer in {
        "prior": Trainer(lr=0.05, weight_decay=1e-4, prior=2.0),
        "l2": Trainer(lr=0.05, weight_decay=1e-4 + 2.0 / 50),
        "constant": Trainer(lr=0.05, weight_decay=1e-4),
    }.items():
        net = MLP(2, 8, np.random.default_rng(1))
        trainer.fit(net, X, y, rows, 40, np.random.default_rng(2))
        fitted[name] = net.theta
    assert torch.equal(fitted["prior"], fitted["l2"])
    assert not torch.equal(fitted["prior"], fitted["constant"])


def test_plot_optimizer_reaches_the_base_model_and_the_clone():
    """``optimizer="adamw"`` is the base model's fit and the clone's, bit for bit as a decoupled
    trainer fits them, and not what Adam's L2 fits."""
    policy, pseudo_X = _labelled_plot(optimizer="adamw", weight_decay=0.5, epsilon=0.0)
    X, y = policy._buffer.labelled_X, policy._buffer.labelled_y
    decoupled, coupled = (
        Trainer(lr=policy.lr, weight_decay=0.5, optimizer=o) for o in OPTIMIZERS[::-1]
    )
    assert decoupled.optimizer == "adamw"
    references = [copy.deepcopy(policy) for _ in range(2)]
    policy.decide(X)  # epsilon 0: no pseudo point, so only the base model is fitted
    for trainer, reference in zip((decoupled, coupled), references, strict=True):
        trainer.fit(reference._model, X, y, np.arange(60), policy.steps, reference._rng)
    assert torch.equal(policy._model.theta, references[0]._model.theta)
    assert not torch.equal(policy._model.theta, references[1]._model.theta)

    reference = copy.deepcopy(policy)
    clone = policy._optimistic_clone(pseudo_X)
    expected = reference._model.clone()
    decoupled.fit(
        expected,
        torch.cat([X, pseudo_X]),
        torch.cat([y, torch.ones(2)]),
        np.arange(62),
        reference.clone_steps,
        reference._rng,
    )
    assert torch.equal(clone.theta, expected.theta)


def test_plot_prior_reaches_the_base_model_and_the_clone():
    """PLOT's ``prior`` is in the base model's fit (lambda / labelled count) and in the clone's
    (lambda / the rows of D_t(R) plus the pseudo points)."""
    policy, pseudo_X = _labelled_plot(prior=3.0, epsilon=0.0)
    X = policy._buffer.labelled_X
    reference = copy.deepcopy(policy)
    policy.decide(X)  # epsilon 0: no pseudo point, so only the base model is fitted
    Trainer(
        lr=policy.lr, weight_decay=policy.weight_decay + 3.0 / 60, optimizer=policy.optimizer
    ).fit(
        reference._model,
        X,
        reference._buffer.labelled_y,
        np.arange(60),
        policy.steps,
        reference._rng,
    )
    assert torch.equal(policy._model.theta, reference._model.theta)

    reference = copy.deepcopy(policy)
    clone = policy._optimistic_clone(pseudo_X)
    expected = reference._model.clone()
    Trainer(
        lr=policy.lr, weight_decay=policy.weight_decay + 3.0 / 62, optimizer=policy.optimizer
    ).fit(
        expected,
        torch.cat([X, pseudo_X]),
        torch.cat([reference._buffer.labelled_y, torch.ones(2)]),
        np.arange(62),
        reference.clone_steps,
        reference._rng,
    )
    assert torch.equal(clone.theta, expected.theta)


def _rejecting_plot(**params) -> PLOT:
    """A PLOT policy whose labelled data repay 20% of the time: it rejects most applicants, at
    logits within the margin."""
    rng = np.random.default_rng(4)
    policy = PLOT(2, seed=2, **SMALL, clone_steps=5, **params)
    policy.learn(rng.normal(0.0, 1.0, (60, 2)).astype(np.float32), rng.random(60) < 0.2)
    policy._n_decided = 500  # as if 500 applicants had been decided
    return policy


def _pseudo_share_of_rejects(policy: PLOT) -> tuple[float, int]:
    """Decide 400 applicants like the labelled ones; the share of base rejects within the margin
    that were pseudo-labelled, and how many such rejects there were."""
    X = np.random.default_rng(5).normal(0.0, 1.0, (400, 2)).astype(np.float32)
    decisions = policy.decide(X)
    logits = _logit(decisions.p_base)
    band = (logits < 0) & (logits >= -policy.margin)
    return float(decisions.pseudo_labelled[band].mean()), int(band.sum())


def test_gap_coin_tries_every_near_miss_half_the_time_whatever_epsilon():
    """``coin="gap"``: ``1 / (2 + gamma_t |2p - 1|)``; with gamma ~ 0 that is 1/2 for every
    reject (epsilon 0 would pseudo-label none), with a huge gamma it is ~0 (epsilon 1 would
    pseudo-label all)."""
    policy = _rejecting_plot(coin="gap", gamma=1e-12, epsilon=0.0)
    share, rejects = _pseudo_share_of_rejects(policy)
    assert rejects > 50 and 0.35 < share < 0.65
    policy = _rejecting_plot(coin="gap", gamma=1e12, epsilon=1.0)
    share, rejects = _pseudo_share_of_rejects(policy)
    assert rejects > 50 and share < 0.02
    # the formula, at t = 500 applicants decided
    policy, _ = _labelled_plot(coin="gap", gamma=10.0)
    logits = torch.tensor([0.0, -1.0, -3.0])
    gap = np.abs(2 / (1 + np.exp(-logits.double().numpy())) - 1)
    assert np.allclose(
        policy._coin_probability(torch.zeros(3, 2), logits), 1 / (2 + 10 * np.sqrt(500) * gap)
    )


def test_decay_coin_is_epsilon_over_the_root_of_the_batch_index():
    policy = _rejecting_plot(coin="decay", epsilon=1.0)
    policy._n_batches = 10_000
    assert policy._coin_probability(torch.zeros(3, 2), torch.zeros(3)) == 0.01
    share, rejects = _pseudo_share_of_rejects(policy)
    assert rejects > 50 and share < 0.1  # a constant coin of 1 would pseudo-label them all


def test_uncertainty_band_keeps_only_rejects_within_nu_widths():
    """``nu``: a reject is pseudo-labelled only if ``f + nu w >= 0``. A tiny nu leaves none of
    the rejects a coin of 1 would give; a huge one all of them; the design gains each outcome
    and travels in the checkpoint."""
    policy = _rejecting_plot(epsilon=1.0, nu=1e-9)
    share, rejects = _pseudo_share_of_rejects(policy)
    assert rejects > 50 and share == 0.0
    policy = _rejecting_plot(epsilon=1.0, nu=1e9)
    share, rejects = _pseudo_share_of_rejects(policy)
    assert rejects > 50 and share == 1.0
    before = policy.state_dict()["z_diag"]
    policy.learn(np.ones((3, 2), np.float32), np.array([1, 0, 1]))
    gained = policy._model.squared_gradient_sum(torch.ones(3, 2)) / policy.hidden
    assert torch.allclose(policy.state_dict()["z_diag"], before + gained)
    assert not torch.equal(gained, torch.zeros_like(gained))
    assert "z_diag" not in PLOT(2).state_dict()  # no band, no design: checkpoints unchanged


def test_l2_candidates_share_minibatches_and_differ_only_in_their_l2():
    """``l2_candidates``: the ladder is weight_decay, 0, 10 weight_decay; every candidate starts
    from the same weights and trains on the same minibatches, so the first (the configured L2)
    is exactly the single base model of ``l2_candidates=1``, and the generator moves on as one
    fit's would (the coins after it are the same)."""
    single, _ = _labelled_plot(epsilon=0.5, weight_decay=1e-4)
    several, _ = _labelled_plot(epsilon=0.5, weight_decay=1e-4, l2_candidates=3)
    assert several.l2_strengths() == [1e-4, 0.0, 1e-3]
    X = single._buffer.labelled_X
    a, b = single.decide(X), several.decide(X)
    assert several._selected == 0  # no outcome scored yet: the configured L2
    assert torch.equal(several._candidates[0].theta, single._model.theta)
    np.testing.assert_array_equal(a.pseudo_labelled, b.pseudo_labelled)
    np.testing.assert_array_equal(a.p_decide, b.p_decide)
    reference = copy.deepcopy(several._candidates[0])
    for k in (1, 2):
        assert not torch.equal(several._candidates[k].theta, reference.theta)
    assert single._rng.bit_generator.state == several._rng.bit_generator.state


def test_l2_candidates_are_scored_out_of_sample_and_the_best_decides():
    """Each outcome adds ``BCE(f_k(x), y)`` at the candidate's weights before it trains on it;
    the candidate with the lowest sum is the base model the batch is decided with. Ignoring the
    parameter (always the first candidate) decides differently."""
    policy, _ = _labelled_plot(epsilon=0.0, weight_decay=1e-4, l2_candidates=3)
    X = policy._buffer.labelled_X
    policy.decide(X)
    late_X = torch.tensor([[0.5, -0.2], [5.5, 6.1], [0.0, 0.3]])
    late_y = torch.tensor([1.0, 0.0, 1.0])
    before = [net.logits(late_X).double() for net in policy._candidates]
    policy.learn(late_X, late_y)
    expected = torch.stack(
        [
            torch.nn.functional.binary_cross_entropy_with_logits(
                f, late_y.double(), reduction="sum"
            )
            for f in before
        ]
    )
    assert torch.allclose(policy._l2_loss, expected)
    # make the third candidate (L2 1e-3) the best by far: it is then the base model
    policy._l2_loss = torch.tensor([5.0, 9.0, 1.0], dtype=torch.float64)
    first = copy.deepcopy(policy)
    first._l2_loss = torch.tensor([1.0, 9.0, 5.0], dtype=torch.float64)
    decisions, ignored = policy.decide(X), first.decide(X)
    assert policy._selected == 2 and policy.selected_l2 == 1e-3 and first._selected == 0
    assert policy._model is policy._candidates[2]
    assert np.array_equal(
        decisions.p_base, torch.sigmoid(policy._candidates[2].logits(X)).double().numpy()
    )
    assert policy._clone_trainer.weight_decay == 1e-3  # the clone continues the selected fit
    assert not np.array_equal(decisions.p_base, ignored.p_base)


def test_l2_reward_score_is_minus_the_reward_of_each_candidates_decision():
    policy, _ = _labelled_plot(epsilon=0.0, l2_candidates=2, l2_score="reward")
    policy.decide(policy._buffer.labelled_X)
    late_X = torch.tensor([[0.5, -0.2], [5.5, 6.1], [0.0, 0.3]])
    late_y = torch.tensor([1.0, 0.0, 1.0])
    lend = [net.logits(late_X) >= 0 for net in policy._candidates]
    policy.learn(late_X, late_y)
    expected = [-float((accept * (2 * late_y - 1)).sum()) for accept in lend]
    assert policy._l2_loss.tolist() == expected


def test_l2_candidates_and_their_scores_survive_a_checkpoint():
    """A restart from a checkpoint (torch.save, weights only, as the server stores it) with the
    buffer put back decides exactly as the policy that never stopped, candidates and scores
    included, even when outcomes since the checkpoint's decide would change the selection."""
    rng = np.random.default_rng(11)
    X = rng.normal(0.0, 1.0, (600, 3)).astype(np.float32)
    y = (X[:, 0] + 0.5 * rng.normal(size=600) > 0).astype(np.int64)
    original = PLOT(3, seed=9, **SMALL, clone_steps=10, epsilon=0.5, l2_candidates=3)
    for _ in range(6):
        rows = rng.integers(0, 600, 32)
        decisions = original.decide(X[rows])
        accepted = rows[decisions.accept]
        original.learn(X[accepted], y[accepted])
    original.decide(X[:32])
    blob = io.BytesIO()
    torch.save(original.state_dict(), blob)
    state = torch.load(io.BytesIO(blob.getvalue()), weights_only=True)
    assert state["l2_thetas"].shape == (3, len(original._model.theta))
    restored = PLOT(3, seed=0, **SMALL, clone_steps=10, epsilon=0.5, l2_candidates=3)
    restored.load_state_dict(state)
    restored.restore_labelled(original._buffer.labelled_X, original._buffer.labelled_y)
    assert restored._selected == original._selected
    assert torch.equal(restored._l2_loss, original._l2_loss)
    for policy in (original, restored):
        policy.learn(X[500:520], y[500:520])  # outcomes that arrived after the checkpoint
    a, b = original.decide(X[300:364]), restored.decide(X[300:364])
    np.testing.assert_array_equal(a.p_decide, b.p_decide)
    np.testing.assert_array_equal(a.accept, b.accept)
    assert restored._selected == original._selected
    for net, twin in zip(original._candidates, restored._candidates, strict=True):
        assert torch.equal(net.theta, twin.theta)


def test_l2_ladder_down_keeps_every_candidate_regularised():
    """``l2_ladder="down"``: decades below ``weight_decay``, each candidate trained with its own
    decay under the base model's optimizer (AdamW by default); no top to cap, so seven
    candidates are allowed where the upward ladder would top at 0.1 x 10^5."""
    policy = PLOT(2, l2_candidates=3, l2_ladder="down")
    assert policy.l2_strengths() == pytest.approx([0.1, 0.01, 0.001])
    assert PLOT(2, l2_candidates=7, l2_ladder="down").l2_strengths()[-1] == pytest.approx(1e-7)
    assert [t.weight_decay for t in policy._candidate_trainers] == pytest.approx([0.1, 0.01, 0.001])
    assert {t.optimizer for t in policy._candidate_trainers} == {"adamw"}


@pytest.mark.parametrize(
    "params",
    [
        {"l2_candidates": 2, "l2_ladder": "up"},
        {"l2_candidates": 0},
        {"l2_candidates": 2, "weight_decay": 0.0},
        {"l2_candidates": 8},  # the ladder would top at 1e-4 x 10^6 = 100
        {"l2_candidates": 2, "l2_score": "accuracy"},
    ],
)
def test_l2_candidates_refuses_what_it_cannot_mean(params):
    with pytest.raises(ValueError):
        PLOT(2, **params)


# -- round 5: the clone anchored to its base model --------------------------------------------


def test_trainer_anchor_adds_the_proximal_pull_to_the_gradient():
    """``anchor=theta_0, anchor_weight=mu`` adds ``mu (theta - theta_0)``: anchored at zero it is
    an L2 of ``mu`` (up to rounding: the fused kernel adds the L2 itself); anchored at the start
    weights it holds the fit near them; without it the fit is the plain one, bit for bit."""
    rng = np.random.default_rng(0)
    X = torch.from_numpy(rng.standard_normal((80, 2)).astype(np.float32))
    y = (X[:, 0] > 0).float()
    start = MLP(2, 8, np.random.default_rng(1))

    def fit(trainer: Trainer, **anchor) -> torch.Tensor:
        net = start.clone()
        trainer.fit(net, X, y, np.arange(80), 40, np.random.default_rng(2), **anchor)
        return net.theta

    plain = fit(Trainer(lr=0.05))
    zero = fit(Trainer(lr=0.05), anchor=torch.zeros_like(plain), anchor_weight=0.3)
    assert torch.allclose(zero, fit(Trainer(lr=0.05, weight_decay=0.3)), atol=1e-5)
    assert not torch.allclose(zero, plain, atol=1e-2)
    assert torch.equal(fit(Trainer(lr=0.05), anchor=start.theta, anchor_weight=0.0), plain)
    held = fit(Trainer(lr=0.05), anchor=start.theta, anchor_weight=100.0)
    assert float((held - start.theta).abs().max()) < 0.05 < float((plain - start.theta).abs().max())


def test_clone_anchor_pulls_the_clone_toward_its_base_model():
    """``clone_anchor=mu``: the clone is trained exactly as a replay with the base weights as the
    anchor; a huge pull keeps its logits at the base's, where no anchor lets them move."""
    policy, pseudo_X = _labelled_plot(clone_anchor=0.5)
    reference = copy.deepcopy(policy)
    clone = policy._optimistic_clone(pseudo_X)
    buffer = reference._buffer
    expected = reference._model.clone()
    reference._trainer.fit(
        expected,
        torch.cat([buffer.labelled_X, pseudo_X]),
        torch.cat([buffer.labelled_y, torch.ones(2)]),
        np.arange(buffer.n + 2),
        reference.clone_steps,
        reference._rng,
        anchor=reference._model.theta,
        anchor_weight=0.5,
    )
    assert torch.equal(clone.theta, expected.theta)

    moved = {}
    for anchor in (None, 100.0):
        policy, pseudo_X = _labelled_plot(clone_anchor=anchor)
        X = torch.cat([policy._buffer.labelled_X, pseudo_X])
        clone = policy._optimistic_clone(pseudo_X)
        moved[anchor] = float((clone.logits(X) - policy._model.logits(X)).abs().max())
    assert moved[100.0] < 0.1 and moved[None] > 0.5


@pytest.mark.parametrize("anchor", [0.0, -1.0, float("inf"), float("nan")])
def test_clone_anchor_refuses_what_it_cannot_mean(anchor):
    with pytest.raises(ValueError):
        PLOT(2, clone_anchor=anchor)


# -- round 7: the margin measured on a screen ------------------------------------------------


def test_a_screen_trained_as_the_base_model_is_the_base_model():
    """``screen_weight_decay``: the screen starts from the base model's weights and trains on its
    minibatches, so a screen with the base model's own training (Adam, the same L2) ends bit for
    bit where the base model does, PLOT then decides exactly as without it, and the generator
    moves on as one fit's would."""
    same = {"epsilon": 0.5, "optimizer": "adam", "weight_decay": 1e-4}
    plain, _ = _labelled_plot(**same, screen_weight_decay=None)
    screened, _ = _labelled_plot(**same, screen_weight_decay=1e-4)
    X = plain._buffer.labelled_X
    a, b = plain.decide(X), screened.decide(X)
    assert screened._screen is not None
    assert torch.equal(screened._screen.theta, screened._model.theta)
    np.testing.assert_array_equal(a.pseudo_labelled, b.pseudo_labelled)
    np.testing.assert_array_equal(a.p_decide, b.p_decide)
    assert plain._rng.bit_generator.state == screened._rng.bit_generator.state


@pytest.mark.parametrize("must_reject", [True, False])
def test_the_margin_is_measured_on_the_screen_which_must_reject_too(must_reject):
    """With a screen, a coin-selected base reject is pseudo-labelled iff the screen rejects it
    within the margin, ``-kappa <= f_screen(x) < 0`` (``screen_must_reject=False``: iff
    ``f_screen(x) >= -kappa``, the rejects the screen would lend to included): a confident base
    model (AdamW, no decay) and a heavily regularised screen (Adam, L2 0.3) disagree about who is
    within the margin, and the pseudo set follows the screen. The screen trains with Adam's
    coupled L2, whatever the base model's optimizer."""
    rng = np.random.default_rng(5)
    X = torch.from_numpy(rng.normal(3.0, 3.0, (200, 2)).astype(np.float32))
    policy = PLOT(
        2, seed=2, hidden=8, steps=200, clone_steps=5, epsilon=1.0, margin=0.5,
        optimizer="adamw", weight_decay=0.0, screen_weight_decay=0.3,
        screen_must_reject=must_reject, margin_laplace=False,
    )  # fmt: skip
    assert policy._screen_trainer is not None
    assert policy._screen_trainer.optimizer == "adam"
    assert policy._screen_trainer.weight_decay == 0.3
    policy.learn(X[:100], (X[:100, 0] > 3).long())
    X = X[100:]
    decisions = policy.decide(X)
    base, screen = policy._model.logits(X), policy._screen.logits(X)
    expected = (base < 0) & (screen >= -0.5)
    if must_reject:
        expected &= screen < 0
    on_base = (base < 0) & (base >= -0.5)
    assert expected.any() and not torch.equal(expected, on_base)
    # base rejects the screen would lend to: left out only if the screen must reject
    disagree = (base < 0) & (screen >= 0)
    assert disagree.any() and bool((expected & disagree).any()) is not must_reject
    np.testing.assert_array_equal(decisions.pseudo_labelled, expected.numpy())


def _play(policy: PLOT, X: np.ndarray, y: np.ndarray, rng, sizes) -> None:
    """Decide batches of these sizes and teach the policy the accepted rows' labels."""
    for size in sizes:
        rows = rng.integers(0, len(X), size)
        accepted = rows[policy.decide(X[rows]).accept]
        policy.learn(X[accepted], y[accepted])


def _restart(original: PLOT, restored: PLOT) -> dict:
    """Load ``original``'s checkpoint (through torch.save, weights only) into ``restored`` and
    put the buffer back, as the engine does after a restart; the checkpoint."""
    blob = io.BytesIO()
    torch.save(original.state_dict(), blob)
    state = torch.load(io.BytesIO(blob.getvalue()), weights_only=True)
    restored.load_state_dict(state)
    restored.restore_labelled(original._buffer.labelled_X, original._buffer.labelled_y)
    return state


def test_the_screen_survives_a_checkpoint():
    """A restart from a checkpoint (torch.save, weights only) with the buffer put back decides
    exactly as the policy that never stopped: the screen's weights are in the checkpoint."""
    rng = np.random.default_rng(11)
    X = rng.normal(0.0, 1.0, (600, 3)).astype(np.float32)
    y = (X[:, 0] + 0.5 * rng.normal(size=600) > 0).astype(np.int64)
    params = {**SMALL, "clone_steps": 10, "epsilon": 0.5, "screen_weight_decay": 1e-2}
    original = PLOT(3, seed=9, **params)
    _play(original, X, y, rng, [32] * 6)
    restored = PLOT(3, seed=0, **params)
    state = _restart(original, restored)
    assert original._screen is not None
    assert torch.equal(state["screen_theta"], original._screen.theta)
    assert restored._screen is not None
    assert torch.equal(restored._screen.theta, original._screen.theta)
    a, b = original.decide(X[300:364]), restored.decide(X[300:364])
    np.testing.assert_array_equal(a.pseudo_labelled, b.pseudo_labelled)
    np.testing.assert_array_equal(a.p_decide, b.p_decide)


@pytest.mark.parametrize("decay", [-1.0, float("inf"), float("nan")])
def test_screen_weight_decay_refuses_what_it_cannot_mean(decay):
    with pytest.raises(ValueError):
        PLOT(2, screen_weight_decay=decay)


# -- round 10: a margin that few labels cannot close ------------------------------------------


def test_after_a_first_batch_with_no_repayer_only_laplaces_margin_leaves_a_reject_to_try():
    """An all-default first batch makes the base model and its screen sure that everyone
    defaults: with the plain margin no reject is within it, so nothing is pseudo-labelled or lent
    to, and no label will ever come to change that (the stall of round 10). With
    ``margin_laplace`` 32 labels cannot rule out a probability of ``sigmoid(-4)``, so every base
    reject is a candidate (all are pseudo-labelled at ``epsilon = 1``) and the clone lends."""
    X = torch.from_numpy(np.random.default_rng(3).normal(0, 1, (32, 4)).astype(np.float32))
    decided = {}
    for laplace in (False, True):
        policy = PLOT(4, seed=1, epsilon=1.0, margin_laplace=laplace)
        policy.decide(X)
        policy.learn(X, torch.zeros(32))
        decided[laplace] = policy.decide(X)
        assert policy._screen is not None
        assert float(policy._screen.logits(X).max()) < -4  # sure of every applicant
    assert not decided[False].pseudo_labelled.any() and not decided[False].accept.any()
    assert decided[True].pseudo_labelled.all() and decided[True].accept.any()


def test_laplaces_margin_tightens_to_the_plain_margin_as_labels_arrive():
    """With ``n`` labels a base reject is a candidate iff ``(n p + 1) / (n + 2) >=
    sigmoid(-kappa)``, ``p`` the screen's probability: looser than ``p >= sigmoid(-kappa)``,
    and by less the more labels there are."""
    rng = np.random.default_rng(8)
    X = torch.from_numpy(rng.normal(0, 1, (400, 3)).astype(np.float32))
    y = (X[:, 0] > 1.2).long()
    loosened = []
    for n in (60, 300):
        policy = PLOT(3, seed=4, epsilon=1.0, margin=2.0, margin_laplace=True)
        policy.learn(X[:n], y[:n])
        decisions = policy.decide(X)
        assert policy._screen is not None
        base, screen = policy._model.logits(X), policy._screen.logits(X)
        p = torch.sigmoid(screen.double())
        expected = (base < 0) & (screen < 0) & ((n * p + 1) / (n + 2) >= 1 / (1 + math.exp(2)))
        np.testing.assert_array_equal(decisions.pseudo_labelled, expected.numpy())
        plain = (base < 0) & (screen < 0) & (screen >= -2)
        assert bool((plain <= expected).all())
        loosened.append(int((expected & ~plain).sum()))
    assert loosened[0] > loosened[1] >= 0


# -- round 16: a loss budget for the exploration ---------------------------------------------


def _budgeted_plot(**params) -> tuple[PLOT, torch.Tensor]:
    """A PLOT policy whose base model rejects one cluster (30% repaid) and lends to the other
    (80%), and a batch of both."""
    rng = np.random.default_rng(5)
    X = np.concatenate([rng.normal(0.0, 0.3, (40, 2)), rng.normal(3.0, 0.3, (40, 2))])
    y = np.concatenate([rng.random(40) < 0.3, rng.random(40) < 0.8]).astype(np.int64)
    policy = PLOT(2, seed=2, **SMALL, clone_steps=15, **params)
    policy.learn(X.astype(np.float32), y)
    batch = np.concatenate([rng.normal(0.0, 0.3, (8, 2)), rng.normal(3.0, 0.3, (8, 2))])
    return policy, torch.tensor(batch, dtype=torch.float32)


def _with_accounts(policy: PLOT, exploration: float, other: float) -> PLOT:
    """A copy of ``policy`` whose loss accounts read ``E_t = exploration``, ``G_t = other``."""
    twin = copy.deepcopy(policy)
    twin._exploration_reward, twin._other_reward = exploration, other
    return twin


def test_loss_budget_books_each_outcome_by_the_base_model_that_decided_it():
    """Rows learnt before any model decided are the other loans'; after a decide, a row the
    base model rejects is the exploration's, any other the other loans', each at +1 repaid and
    -1 default: booked by the base model, not by the clone that decided the batch."""
    policy, late_X = _budgeted_plot(epsilon=1.0, loss_budget=0.1)
    history_reward = float((2 * policy._buffer.labelled_y - 1).sum())
    assert (policy._exploration_reward, policy._other_reward) == (0.0, history_reward)
    late_y = torch.tensor([1, 0] * 8)
    decisions = policy.decide(late_X)  # fits the base model that decided these rows
    assert decisions.pseudo_labelled.any()  # the clone decided, and differs from the base
    rejected = policy._model.logits(late_X) < 0
    by_clone = policy._optimistic_model.logits(late_X) < 0
    assert rejected.any() and not rejected.all() and not torch.equal(rejected, by_clone)
    reward = (2 * late_y - 1).double()
    before = (policy._exploration_reward, policy._other_reward)
    policy.learn(late_X, late_y)
    assert (policy._exploration_reward, policy._other_reward) == pytest.approx(
        (before[0] + float(reward[rejected].sum()), before[1] + float(reward[~rejected].sum()))
    )


def test_loss_budget_empties_the_pseudo_set_once_spent_and_survives_a_checkpoint():
    """Past the budget (the exploration lost more than alpha times the other loans' earnings
    plus the allowance) nothing is pseudo-labelled and the base model decides the batch; within
    it, at its edge included, PLOT explores as without a budget. The accounts are in the
    checkpoint."""
    policy, X = _budgeted_plot(epsilon=1.0, loss_budget=0.5, loss_allowance=4)
    unbounded, _ = _budgeted_plot(epsilon=1.0)
    bounded = unbounded.decide(X)
    assert bounded.pseudo_labelled.any()
    for exploration, other in [(-8.0, 9.0), (-8.5, 9.0), (-3.5, -20.0)]:  # within, at the edge
        free = _with_accounts(policy, exploration, other).decide(X)
        np.testing.assert_array_equal(free.p_decide, bounded.p_decide)
    # past it; other loans that lost give no budget beyond the allowance
    for exploration, other in [(-8.6, 9.0), (-5.0, -20.0)]:
        spent = _with_accounts(policy, exploration, other)
        none = spent.decide(X)
        assert not none.pseudo_labelled.any()
        np.testing.assert_array_equal(none.p_decide, none.p_base)
    state = spent.state_dict()
    assert state["loss_accounts"].tolist() == [-5.0, -20.0]
    restored, _ = _budgeted_plot(epsilon=1.0, loss_budget=0.5, loss_allowance=4)
    restored.load_state_dict(state)
    assert (restored._exploration_reward, restored._other_reward) == (-5.0, -20.0)
    assert "loss_accounts" not in unbounded.state_dict()  # no budget: checkpoints as before


@pytest.mark.parametrize("params", [{"loss_budget": -0.1}, {"loss_allowance": math.inf}])
def test_loss_budget_refuses_what_it_cannot_mean(params):
    with pytest.raises(ValueError):
        PLOT(2, **params)


# -- round 17: a bootstrapped Thompson coin --------------------------------------------------


def test_trainer_offset_is_a_fixed_logit_added_to_the_networks():
    """``fit(..., offset=o)`` fits ``f + o``: with a constant offset ``c`` (and no decay, which
    would also pull on the output bias) it takes the very steps of a network whose output bias
    is ``c`` higher, so the two end ``c`` apart in that bias and equal elsewhere."""
    rng = np.random.default_rng(1)
    X = torch.from_numpy(rng.normal(size=(64, 3)).astype(np.float32))
    y = torch.from_numpy((rng.random(64) < 0.5).astype(np.float32))
    net = MLP(3, 8, np.random.default_rng(2))
    shifted = net.clone()
    shifted.b2.add_(1.5)
    trainer = Trainer(lr=0.05)
    trainer.fit(
        net,
        X,
        y,
        np.arange(64),
        30,
        np.random.default_rng(3),
        offset=lambda xb: torch.full((len(xb),), 1.5),
    )
    trainer.fit(shifted, X, y, np.arange(64), 30, np.random.default_rng(3))
    assert torch.allclose(net.b2 + 1.5, shifted.b2, atol=1e-6)
    assert torch.allclose(net.theta[:-1], shifted.theta[:-1], atol=1e-6)
    assert not torch.allclose(net.b2, shifted.b2, atol=1e-3)


def _bootstrap_plot(**params) -> tuple[PLOT, torch.Tensor]:
    """A PLOT policy with the bootstrap coin, 60 labelled rows learnt in two parts, and a batch."""
    rng = np.random.default_rng(6)
    X = rng.normal(0.0, 1.0, (60, 2)).astype(np.float32)
    y = (rng.random(60) < 0.3).astype(np.int64)
    policy = PLOT(2, seed=3, **SMALL, clone_steps=5, coin="bootstrap", **params)
    policy.learn(X[:25], y[:25])
    policy.learn(X[25:], y[25:])
    return policy, torch.from_numpy(rng.normal(0.0, 1.0, (200, 2)).astype(np.float32))


def test_bootstrap_coin_is_the_share_of_members_that_would_lend():
    """``epsilon_j`` is the share of members with ``f_k(x_j) + beta p_k(x_j) >= 0``, never
    below ``epsilon``: the prior counts (with the fitted parts at 0 it alone decides), and with
    one member of four lending to everyone and the rest to no one, a quarter (or the floor
    above it); with all lending, every candidate is pseudo-labelled, with none, no one is and
    the base model decides (at a floor of 0)."""
    policy, X = _bootstrap_plot(bootstrap_prior=2.0, epsilon=0.0)
    policy._fit()  # the screen, the base model and the members
    base_logits = policy._model.logits(X)
    assert policy._screen is not None
    candidates = policy._pseudo_candidates(X, base_logits, policy._screen.logits(X))
    assert candidates.sum() > 20
    for member in policy._members:
        member.theta.zero_()
    priors = torch.stack([2.0 * prior.logits(X) for prior in policy._member_priors])
    share = (priors >= 0).double().mean(0).numpy()
    assert 0 < share.mean() < 1
    np.testing.assert_array_equal(policy._coin_probability(X, base_logits), share)
    for k, member in enumerate(policy._members):
        member.b2.add_(1e4 if k == 0 else -1e4)
    np.testing.assert_array_equal(policy._coin_probability(X, base_logits), 0.25)
    policy.epsilon = 0.4
    np.testing.assert_array_equal(policy._coin_probability(X, base_logits), 0.4)
    policy.epsilon = 0.0
    for bias, expected in [(1e4, candidates), (-1e4, torch.zeros_like(candidates))]:
        for member in policy._members:
            member.b2.fill_(bias)
        decisions = policy._decide(X)
        np.testing.assert_array_equal(decisions.pseudo_labelled, expected.numpy())
    np.testing.assert_array_equal(decisions.p_decide, decisions.p_base)


def test_bootstrap_members_fit_their_own_copies_of_the_rows_with_their_priors():
    """Member ``k`` trains as the screen does (or as the base model: ``bootstrap_training``),
    ``steps`` steps on the labelled rows each repeated ``w_ik ~ Poisson(1)`` times, with
    ``beta p_k(x)`` as offsets; the copies depend on the rows' order only, not on the fits
    between their arrivals."""
    policy, _ = _bootstrap_plot(bootstrap_prior=0.5)
    reference = copy.deepcopy(policy)
    policy._fit_members()
    copies = policy._member_copies
    assert copies.shape == (4, 60) and copies.min() == 0 and 0.6 < copies.mean() < 1.4
    assert len({tuple(member) for member in copies}) == 4  # each member its own resample
    X, y = reference._buffer.labelled_X, reference._buffer.labelled_y
    for k, member in enumerate(policy._members):
        expected = reference._members[k].clone()
        prior = reference._member_priors[k]
        reference._member_trainer().fit(
            expected,
            X,
            y,
            np.repeat(np.arange(60), copies[k]),
            reference.steps,
            reference._rng,
            offset=lambda xb, prior=prior: 0.5 * prior.logits(xb),
        )
        assert torch.equal(member.theta, expected.theta)
    trainer = reference._member_trainer()
    assert (trainer.optimizer, trainer.weight_decay) == ("adam", reference.screen_weight_decay)
    as_base, _ = _bootstrap_plot(bootstrap_training="base")
    assert as_base._member_trainer() is as_base._trainer  # AdamW, the base model's decay
    selecting, _ = _bootstrap_plot(bootstrap_training="base", l2_candidates=2)
    selecting._use(1)  # the candidate that decides now
    assert selecting._member_trainer() is selecting._candidate_trainers[1]
    # the copies drawn at a fit after 25 rows and another after 60 are those of one fit
    rng = np.random.default_rng(6)
    rows, labels = rng.normal(0.0, 1.0, (60, 2)).astype(np.float32), rng.random(60) < 0.3
    twice = PLOT(2, seed=3, **SMALL, coin="bootstrap", bootstrap_prior=0.5)
    twice.learn(rows[:25], labels[:25])
    twice._fit_members()
    twice.learn(rows[25:], labels[25:])
    twice._fit_members()
    np.testing.assert_array_equal(twice._member_copies, copies)


def test_a_member_whose_resample_is_empty_waits_for_rows():
    """With one labelled row a member may draw it 0 times: it is not fitted (a fit of no rows
    would fail), and the others are."""
    policy = PLOT(2, seed=0, **SMALL, coin="bootstrap")
    policy.learn(np.zeros((1, 2), dtype=np.float32), np.ones(1))
    before = [member.theta.clone() for member in policy._members]
    policy._fit_members()
    empty = policy._member_copies[:, 0] == 0
    assert empty.any() and not empty.all()
    for member, theta, unfitted in zip(policy._members, before, empty, strict=True):
        assert torch.equal(member.theta, theta) == unfitted


def test_bootstrap_members_survive_a_checkpoint():
    """A restart from a checkpoint with the buffer put back decides as the policy that never
    stopped, and its members stay bit for bit the same through later decides: their fitted
    weights are in the checkpoint, their priors and copies follow from the seed and the rows
    (at Adult's width, where a prior's logits cached as rows arrive would round differently
    from the same rows put back at once)."""
    rng = np.random.default_rng(12)
    X = rng.normal(0.0, 1.0, (600, 108)).astype(np.float32)
    y = (X[:, 0] + 0.5 * rng.normal(size=600) > 0).astype(np.int64)
    params = {"steps": 10, "clone_steps": 10, "coin": "bootstrap", "bootstrap_members": 3}
    original = PLOT(108, seed=9, **params)
    _play(original, X, y, rng, [32, 7, 19, 32, 3, 25])  # uneven arrivals
    restored = PLOT(108, seed=9, **params)
    assert _restart(original, restored)["member_thetas"].shape[0] == 3
    for _ in range(4):
        rows = rng.integers(0, 600, 32)
        a, b = original.decide(X[rows]), restored.decide(X[rows])
        assert a.pseudo_labelled.any()
        np.testing.assert_array_equal(a.pseudo_labelled, b.pseudo_labelled)
        np.testing.assert_array_equal(a.p_decide, b.p_decide)
        for mine, theirs in zip(original._members, restored._members, strict=True):
            assert torch.equal(mine.theta, theirs.theta)
        accepted = rows[a.accept]
        original.learn(X[accepted], y[accepted])
        restored.learn(X[accepted], y[accepted])
    assert "member_thetas" not in PLOT(3, **SMALL).state_dict()  # the default: as before


@pytest.mark.parametrize(
    "params",
    [
        {"coin": "thompson"},
        {"bootstrap_members": 0},
        {"bootstrap_members": 2.5},
        {"bootstrap_prior": -1.0},
        {"bootstrap_prior": math.inf},
        {"bootstrap_training": "clone"},
    ],
)
def test_bootstrap_coin_refuses_what_it_cannot_mean(params):
    with pytest.raises(ValueError):
        PLOT(2, **params)


# -- round 19: the optimism's lifetime set on purpose (pseudo_draws) ---------------------------


def test_pinned_rows_fill_exactly_their_draws_and_the_rest_draw_from_the_rows():
    """``pinned`` rows take exactly ``pinned_draws`` slots each, spread over the steps, and
    every other slot is one of ``rows``; with more copies than slots every slot is pinned,
    the rows that lose a copy drawn; without pinned rows the stream is the plain one."""
    rows, pinned = np.arange(50), np.array([100, 101, 102])

    def draws(steps: int = 40, seed: int = 4, **pin) -> np.ndarray:
        batches = _minibatch_indices(rows, steps, 8, np.random.default_rng(seed), **pin)
        return torch.stack(list(batches)).numpy()

    drawn = draws(pinned=pinned, pinned_draws=5)
    assert drawn.shape == (40, 8)
    assert [int((drawn == row).sum()) for row in pinned] == [5, 5, 5]
    assert bool((drawn[drawn < 100] < 50).all()) and int((drawn < 50).sum()) == 320 - 15
    pinned_steps = np.nonzero(drawn >= 100)[0]  # spread over the steps, not the first slots
    assert pinned_steps.min() < 10 and pinned_steps.max() >= 30
    # 10**7 copies of each row would take 240 MB: capped at the 320 slots
    tracemalloc.start()
    full = draws(pinned=pinned, pinned_draws=10**7)
    peak = tracemalloc.get_traced_memory()[1]
    tracemalloc.stop()
    assert sorted(int((full == row).sum()) for row in pinned) == [106, 107, 107]
    assert peak < 5_000_000

    def loser(seed: int) -> int:  # the row with one copy fewer
        counts = [(draws(seed=seed, pinned=pinned, pinned_draws=10**7) == r).sum() for r in pinned]
        return int(pinned[np.argmin(counts)])

    losers = {loser(seed) for seed in range(6)}
    assert len(losers) > 1  # which row loses a copy is drawn, not always the last
    plain = draws()
    for none in (
        {"pinned": None, "pinned_draws": 5},
        {"pinned": np.array([], int), "pinned_draws": 5},
        {"pinned": pinned, "pinned_draws": 0},
    ):
        assert np.array_equal(draws(**none), plain)
    # over several chunks of steps (600 steps: 256 + 256 + 88) as exactly, spread over the
    # chunks and within them
    many = draws(steps=600, seed=5, pinned=pinned, pinned_draws=7)
    assert [int((many == row).sum()) for row in pinned] == [7, 7, 7]
    pinned_steps = np.nonzero(many >= 100)[0]
    assert pinned_steps.min() < 256 and pinned_steps.max() >= 512
    assert (pinned_steps % 256).max() > 128
    # and which rows land in which chunk is random, not the rows' order
    forty = np.arange(100, 140)
    spread = draws(steps=600, seed=6, pinned=forty, pinned_draws=1)
    early = sorted(int(r) for r in np.unique(spread[:256]) if r >= 100)
    assert 0 < len(early) < 40 and early != list(range(100, 100 + len(early)))


def test_the_prior_counts_the_pinned_rows_among_the_rows():
    """The prior's L2 is ``lambda / n`` over the rows a call trains on, pinned ones included,
    as when they are drawn uniformly with the others."""
    rng = np.random.default_rng(0)
    X = torch.from_numpy(rng.standard_normal((60, 2)).astype(np.float32))
    y = (X[:, 0] > 0).float()
    start = MLP(2, 8, np.random.default_rng(1))
    rows, pinned = np.arange(50), np.arange(50, 60)

    def fit(trainer: Trainer) -> torch.Tensor:
        net = start.clone()
        trainer.fit(net, X, y, rows, 30, np.random.default_rng(2), pinned=pinned, pinned_draws=3)
        return net.theta

    with_prior = fit(Trainer(lr=0.05, prior=6.0, optimizer="adam"))
    assert torch.equal(with_prior, fit(Trainer(lr=0.05, weight_decay=6.0 / 60, optimizer="adam")))


def test_pseudo_draws_pins_the_pseudo_points_and_draws_the_rest_from_the_focus_set():
    """``pseudo_draws=D``: the clone is the base model trained on minibatches in which each
    pseudo point fills exactly D slots and the others are drawn from D_t(R) alone, replayed by
    hand bit for bit; it is not the uniform draw's clone."""
    policy, pseudo_X = _labelled_plot(radius=1.5, pseudo_draws=4)
    reference = copy.deepcopy(policy)
    clone = policy._optimistic_clone(pseudo_X)
    buffer = reference._buffer
    rows = reference._focus(pseudo_X)[0]
    expected = reference._model.clone()
    reference._trainer.fit(
        expected,
        torch.cat([buffer.labelled_X, pseudo_X]),
        torch.cat([buffer.labelled_y, torch.ones(2)]),
        rows,
        reference.clone_steps,
        reference._rng,
        pinned=np.array([buffer.n, buffer.n + 1]),
        pinned_draws=4,
    )
    assert torch.equal(clone.theta, expected.theta)
    uniform, _ = _labelled_plot(radius=1.5)
    assert not torch.equal(uniform._optimistic_clone(pseudo_X).theta, clone.theta)


def test_pseudo_draws_with_an_empty_focus_set_draws_the_pseudo_points_alone():
    """No labelled row within ``R`` of a pseudo point: nothing to draw the other slots from, so
    the clone trains on the pseudo points alone, as the uniform draw does."""
    far = torch.tensor([[50.0, 50.0], [-50.0, 50.0]])
    pinned, _ = _labelled_plot(radius=0.01, pseudo_draws=4)
    uniform, _ = _labelled_plot(radius=0.01)
    assert len(pinned._focus(far)[0]) == 0
    assert torch.equal(pinned._optimistic_clone(far).theta, uniform._optimistic_clone(far).theta)


@pytest.mark.parametrize("draws", [0, -1, 2.5, True])
def test_pseudo_draws_refuses_what_it_cannot_mean(draws):
    with pytest.raises(ValueError):
        PLOT(2, pseudo_draws=draws)


# -- round 20: the labels like the applicant (margin_count="leverage") --------------------------


def _one_cluster_of_defaulters(
    repaid: float = 0.0, **params
) -> tuple[PLOT, torch.Tensor, torch.Tensor, list[MLP]]:
    """A PLOT policy that has lent to 200 applicants of one cluster, every one of whom
    defaulted (32 labels, a fit, 168 more; with ``repaid``, about that share repaid), a batch
    of that cluster and of a far one nobody has seen, and the margin network as each group of
    labels arrived."""
    rng = np.random.default_rng(4)
    seen = torch.from_numpy(rng.normal(0.0, 0.3, (200, 2)).astype(np.float32))
    unseen = torch.from_numpy(rng.normal(6.0, 0.3, (16, 2)).astype(np.float32))
    outcomes = torch.from_numpy((rng.random(200) < repaid).astype(np.float32))
    policy = PLOT(2, seed=3, **{**SMALL, "steps": 300}, epsilon=1.0, clone_steps=5, **params)
    assert policy._screen is not None
    arrivals = []
    for rows, labels in ((seen[:32], outcomes[:32]), (seen[32:], outcomes[32:])):
        policy.decide(rows[:32])
        arrivals.append(policy._screen.clone())
        policy.learn(rows, labels)
    return policy, seen[:16], unseen, arrivals


def _candidates(policy: PLOT, X: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """The base and screen logits of ``X`` and the rejects the coin may pseudo-label."""
    assert policy._screen is not None
    base_logits, screen_logits = policy._model.logits(X), policy._screen.logits(X)
    return base_logits, screen_logits, policy._pseudo_candidates(X, base_logits, screen_logits)


def test_the_leverage_count_is_what_the_screen_saw_near_the_applicant():
    """``n_x = df / h(x)`` over the design of the screen's hidden features, each labelled row
    at the screen's weights when its label arrived: about the 200 labels for the seen
    cluster, a few for the unseen one; the plain count is 200 for both."""
    policy, seen, unseen, arrivals = _one_cluster_of_defaulters(margin_count="leverage")
    plain, _, _, _ = _one_cluster_of_defaulters()
    assert policy._screen is not None and policy._leverage_design is not None
    # the second group arrived at the screen's first fit, not at the base model's weights
    assert not torch.equal(arrivals[1].theta, policy._model.theta)
    assert not torch.equal(arrivals[0].theta, arrivals[1].theta)
    labelled = policy._buffer.labelled_X
    design = torch.eye(9, dtype=torch.float64)
    for network, rows in zip(arrivals, (labelled[:32], labelled[32:]), strict=True):
        phi = _hidden_and_constant(network, rows)
        design += phi.T @ phi
    torch.testing.assert_close(policy._leverage_design.matrix, design)
    inverse, phi = torch.linalg.inv(design), _hidden_and_constant(policy._screen, unseen)
    expected = (9 - inverse.trace()) / ((phi @ inverse) * phi).sum(1)
    torch.testing.assert_close(policy._label_counts(unseen), expected)
    counts_seen, counts_unseen = policy._label_counts(seen), policy._label_counts(unseen)
    assert isinstance(counts_seen, torch.Tensor) and isinstance(counts_unseen, torch.Tensor)
    assert float(counts_seen.median()) > 100 and float(counts_unseen.max()) < 10
    assert plain._label_counts(unseen) == 200.0


def test_with_the_leverage_count_labels_elsewhere_cannot_close_the_margin():
    """200 labelled defaulters close Laplace's margin on every reject with the plain count
    (``n > 53`` at ``kappa = 4``); counting the labels like each applicant keeps it open where
    none were seen, and only there."""
    candidates = {}
    for count in ("labels", "leverage"):
        policy, seen, unseen, _ = _one_cluster_of_defaulters(margin_count=count)
        base_logits, screen_logits, candidates[count] = _candidates(
            policy, torch.cat([seen, unseen])
        )
        assert float(base_logits.max()) < 0 and float(screen_logits.max()) < -4
    assert not candidates["labels"].any()
    assert candidates["leverage"].tolist() == [False] * 16 + [True] * 16


def test_margin_novelty_keeps_the_optimism_where_no_label_is_like_the_applicant():
    """A quarter of the seen cluster repaid: the screen puts most of its rejects inside
    Laplace's margin, and the leverage count pseudo-labels them. Counting the
    screen's probability as 0 (``margin_novelty``) leaves the unseen cluster's rejects only,
    the labels like them being few; with the plain count, 200 labels close it everywhere."""
    candidates, screens = {}, {}
    for name, params in {
        "leverage": {"margin_count": "leverage"},
        "novelty": {"margin_count": "leverage", "margin_novelty": True},
        "plain novelty": {"margin_novelty": True},
    }.items():
        policy, seen, unseen, _ = _one_cluster_of_defaulters(repaid=0.25, **params)
        base_logits, screens[name], candidates[name] = _candidates(
            policy, torch.cat([seen, unseen])
        )
        assert float(base_logits.max()) < 0
    assert float(screens["leverage"][16:].max()) < -4  # sure, and wrong to be
    assert int(candidates["leverage"][:16].sum()) >= 8 and bool(candidates["leverage"][16:].all())
    assert candidates["novelty"].tolist() == [False] * 16 + [True] * 16
    assert not candidates["plain novelty"].any()


def test_margin_novelty_with_the_plain_count_is_open_through_53_labels():
    """With the plain count the screen no longer matters: every base reject is plausible while
    ``n + 2 <= 1 + e^4`` (through 53 labels, all defaults here) and none from 54 on."""
    rng = np.random.default_rng(4)
    X = torch.from_numpy(rng.normal(0.0, 0.3, (60, 2)).astype(np.float32))
    opened = []
    for n in (53, 54):
        policy = PLOT(2, seed=3, **{**SMALL, "steps": 50}, epsilon=1.0, margin_novelty=True)
        policy.decide(X[:n])
        policy.learn(X[:n], torch.zeros(n))
        policy.decide(X[:1])  # the fit on the n labels, which _candidates reads
        base_logits, _, candidates = _candidates(policy, X)
        assert bool((base_logits < 0).all())
        opened.append(candidates.tolist())
    assert opened == [[True] * 60, [False] * 60]


@pytest.mark.parametrize(
    "params", [{"margin": None}, {"margin_laplace": False}], ids=["no margin", "plain margin"]
)
def test_margin_novelty_refuses_a_margin_it_would_not_count_for(params):
    with pytest.raises(ParameterError) as refused:
        PLOT(2, margin_novelty=True, **params)
    assert refused.value.fields[0] == "margin_novelty"


def test_margin_recurrence_opens_a_reject_once_its_label_would_pay_for_itself():
    """A margin shut on the screen's ``p = 0.24`` and ``0.26`` (``f >= -0.5``, ``p >=
    0.38``): with ``margin_recurrence`` a reject the policy has rejected ``c`` times before is
    plausible iff ``p >= 1 / (c + 2)``. Each decide adds one per rejection of the row (twice
    in one batch: two), an accepted or unseen row nothing, and the counts survive a
    checkpoint."""
    shut = {"margin": 0.5, "margin_laplace": False}
    policy, seen, _, _ = _one_cluster_of_defaulters(**shut, margin_recurrence=True)
    twin, _, _, _ = _one_cluster_of_defaulters(**shut)
    rows = seen[:3]  # accepted in the accept-all first batch: no rejection counted yet
    assert not policy.decide(torch.stack([rows[0], rows[0], rows[1]])).accept.any()
    base = torch.full((3,), -1.0)
    cases = ((0.26, [True, False, False]), (0.24, [False] * 3), (0.34, [True, True, False]))
    for p, plausible in cases:
        screen = torch.full((3,), math.log(p / (1 - p)))  # c = 2, 1, 0: 1/4, 1/3, 1/2
        assert policy._plausible_rejects(rows, base, screen).tolist() == plausible
        assert not twin._plausible_rejects(rows, base, screen).any()
    twin.decide(rows)  # without the option nothing is counted, nor checkpointed
    assert twin._rejections == {} and "rejections" not in twin.state_dict()
    restarted = PLOT(2, seed=3, **SMALL, **shut, margin_recurrence=True)
    restarted.load_state_dict(policy.state_dict())
    screen = torch.full((3,), math.log(0.26 / 0.74))
    assert restarted._plausible_rejects(rows, base, screen).tolist() == [True, False, False]


def test_margin_recurrence_counts_a_row_with_minus_zero_as_the_same_applicant():
    """The count's key is the row's values: ``-0.0`` and ``0.0`` are one applicant (a client
    may send either), another value another."""
    rows = torch.tensor([[-0.0, 1.5], [0.0, 1.5], [0.0, -1.5]])
    keys = PLOT._applicant_keys(rows).tolist()
    assert keys[0] == keys[1] != keys[2]


def test_margin_recurrence_refuses_to_widen_no_margin():
    with pytest.raises(ParameterError) as refused:
        PLOT(2, margin_recurrence=True, margin=None)
    assert refused.value.fields[0] == "margin_recurrence"


def test_margin_rejected_gives_an_applicant_rejected_before_its_own_margin():
    """``margin_rejected``: a reject the policy has rejected before is within the second margin
    on the plain count over all ``n = 200`` labels, ``(200 p + 1) / 202 >= sigmoid(-kappa')``,
    whatever the leverage count says; a first-time reject within ``margin`` as usual. At ``p =
    0.01`` the plain count is shut at ``kappa' = 4`` (0.0149 >= 0.0180 fails) and open at 4.5
    (sigmoid(-4.5) = 0.0110); at ``kappa = 2`` the leverage count shuts the seen cluster
    (about 200 labels like it) and the unseen cluster's few labels keep its margin open."""
    params = {"margin_count": "leverage", "margin": 2.0}
    policy, seen, unseen, _ = _one_cluster_of_defaulters(**params, margin_rejected=4.5)
    twin, _, _, _ = _one_cluster_of_defaulters(**params)
    rows = torch.cat([seen[:3], unseen[:1]])  # seen[:3]: lent to in the first batch
    base = torch.full((4,), -1.0)
    screen = torch.full((4,), math.log(0.01 / 0.99))
    first_time = twin._plausible_rejects(rows, base, screen).tolist()
    assert first_time == [False, False, False, True]  # the seen cluster's margin is shut
    assert policy._plausible_rejects(rows, base, screen).tolist() == first_time
    batch = torch.stack([rows[0], rows[0], rows[1]])
    assert not policy.decide(batch).accept.any() and not twin.decide(batch).accept.any()
    # the decide refitted the screen (the same in both): the first-time margin as the twin's
    first_time = twin._plausible_rejects(rows, base, screen).tolist()
    assert first_time[:3] == [False] * 3
    again = [True, True, False, first_time[3]]  # rejected twice, once, never
    assert policy._plausible_rejects(rows, base, screen).tolist() == again
    # the counts are in the checkpoint (the labels in the buffer: the same 200 rows)
    narrower, _, _, _ = _one_cluster_of_defaulters(**params, margin_rejected=4.0)
    narrower.load_state_dict(policy.state_dict())
    assert narrower._plausible_rejects(rows, base, screen).tolist() == first_time
    restarted, _, _, _ = _one_cluster_of_defaulters(**params, margin_rejected=4.5)
    assert restarted._plausible_rejects(rows, base, screen).tolist() != again
    restarted.load_state_dict(policy.state_dict())
    assert restarted._plausible_rejects(rows, base, screen).tolist() == again


@pytest.mark.parametrize(
    "params",
    [
        {"margin_rejected": 0.0},
        {"margin_rejected": math.inf},
        {"margin_rejected": 4.0, "margin": None},
        {"margin_rejected": 4.0, "margin_laplace": False},
    ],
)
def test_margin_rejected_refuses_a_margin_it_cannot_read(params):
    with pytest.raises(ParameterError) as refused:
        PLOT(2, **params)
    assert refused.value.fields[0] == "margin_rejected"


def test_the_leverage_design_survives_a_checkpoint():
    rng = np.random.default_rng(12)
    X = rng.normal(0.0, 1.0, (600, 3)).astype(np.float32)
    y = (X[:, 0] + 0.5 * rng.normal(size=600) > 0).astype(np.int64)
    params = {**SMALL, "clone_steps": 10, "epsilon": 0.5, "margin_count": "leverage"}
    original = PLOT(3, seed=9, **params)
    _play(original, X, y, rng, [32] * 6)
    restored = PLOT(3, seed=0, **params)
    state = _restart(original, restored)
    assert original._leverage_design is not None and restored._leverage_design is not None
    assert torch.equal(state["leverage_design"], original._leverage_design.matrix)
    assert torch.equal(restored._leverage_design.matrix, original._leverage_design.matrix)
    a, b = original.decide(X[300:364]), restored.decide(X[300:364])
    np.testing.assert_array_equal(a.pseudo_labelled, b.pseudo_labelled)
    np.testing.assert_array_equal(a.p_decide, b.p_decide)


def test_margin_count_refuses_what_it_cannot_mean():
    with pytest.raises(ValueError):
        PLOT(2, margin_count="neighbours")


@pytest.mark.parametrize(("after", "open_to_all"), [(0, False), (200, False), (201, True)])
def test_margin_after_opens_the_margin_on_every_reject_until_that_many_labels(after, open_to_all):
    """With 200 labels, all defaults, the plain count closes the margin on every reject; with
    ``margin_after`` above 200 the margin does not apply yet, and every base reject is a
    candidate; from 200 on it applies."""
    policy, seen, unseen, _ = _one_cluster_of_defaulters(margin_after=after)
    base_logits, _, candidates = _candidates(policy, torch.cat([seen, unseen]))
    assert bool((base_logits < 0).all())
    assert candidates.tolist() == [open_to_all] * 32


def test_margin_after_opens_the_plain_margin_too():
    """The window comes before the margin, whichever margin it is."""
    policy, seen, unseen, _ = _one_cluster_of_defaulters(margin_after=201, margin_laplace=False)
    _, screen_logits, candidates = _candidates(policy, torch.cat([seen, unseen]))
    assert policy.margin is not None
    assert bool((screen_logits < -policy.margin).all())  # outside the plain margin
    assert bool(candidates.all())


@pytest.mark.parametrize(
    "params", [{"margin": None}, {"margin_laplace": False}], ids=["no margin", "plain margin"]
)
def test_the_leverage_count_refuses_a_margin_it_would_not_count_for(params):
    with pytest.raises(ParameterError) as refused:
        PLOT(2, margin_count="leverage", **params)
    assert refused.value.fields[0] == "margin_count"


@pytest.mark.parametrize("after", [-1, 2.5, True])
def test_margin_after_refuses_what_it_cannot_mean(after):
    with pytest.raises(ValueError):
        PLOT(2, margin_after=after)
