"""The hand-written gradients and Adam update against autograd and torch.optim.Adam."""

import numpy as np
import pytest
import torch

from service.policies import trainer
from service.policies.network import MLP
from service.policies.trainer import Trainer


def autograd_twin(net: MLP) -> torch.nn.Sequential:
    """The same network as a torch module, with the same weights."""
    d, h = net.n_features, net.hidden
    twin = torch.nn.Sequential(torch.nn.Linear(d, h), torch.nn.ReLU(), torch.nn.Linear(h, 1))
    with torch.no_grad():
        twin[0].weight.copy_(net.W1.T)
        twin[0].bias.copy_(net.b1)
        twin[2].weight.copy_(net.w2[None])
        twin[2].bias.copy_(net.b2)
    return twin


def flat(twin: torch.nn.Sequential) -> torch.Tensor:
    W1, b1, W2, b2 = (p.detach() for p in twin.parameters())
    return torch.cat([W1.T.flatten(), b1, W2.flatten(), b2])


TORCH_OPTIMIZERS = {"adam": torch.optim.Adam, "adamw": torch.optim.AdamW}


def _offset(xb: torch.Tensor) -> torch.Tensor:
    """A per-row logit offset that depends on the row (as a bootstrap member's prior does)."""
    return 2 * xb[:, 0] - xb[:, 1]


@pytest.mark.parametrize("fused", [True, False])
@pytest.mark.parametrize(("weighted", "offset"), [(False, None), (True, None), (False, _offset)])
@pytest.mark.parametrize(
    ("optimizer", "weight_decay"), [("adam", 0.0), ("adam", 0.3), ("adamw", 3.0)]
)
def test_training_matches_autograd_and_torch_adam(
    weighted: bool, offset, fused: bool, optimizer: str, weight_decay: float, monkeypatch
) -> None:
    if not fused:  # the plain in-place Adam, used where torch lacks the fused kernel
        monkeypatch.setitem(trainer._FUSED, optimizer, None)
    rng = np.random.default_rng(0)
    n, d, steps = 200, 7, 25
    X = torch.from_numpy(rng.standard_normal((n, d)).astype(np.float32))
    y = torch.from_numpy((rng.random(n) < 0.4).astype(np.float32))
    weight = torch.from_numpy(rng.uniform(0.5, 3, n).astype(np.float32)) if weighted else None
    net = MLP(d, 5, rng)
    twin = autograd_twin(net)
    initial = net.theta.clone()

    # the same minibatches for both: replay the trainer's draws from a copy of its generator
    draws = np.random.default_rng(1).integers(0, n, size=(steps, 32))
    Trainer(lr=0.01, weight_decay=weight_decay, optimizer=optimizer).fit(
        net, X, y, np.arange(n), steps, np.random.default_rng(1), weight=weight, offset=offset
    )

    torch_optimizer = TORCH_OPTIMIZERS[optimizer](
        twin.parameters(), lr=0.01, weight_decay=weight_decay
    )
    for idx in draws:
        idx = torch.from_numpy(idx)
        logits = twin(X[idx]).squeeze(1) + (offset(X[idx]) if offset else 0)
        losses = torch.nn.functional.binary_cross_entropy_with_logits(
            logits, y[idx], reduction="none"
        )
        loss = (losses * (weight[idx] if weighted else 1)).mean()
        torch_optimizer.zero_grad()
        loss.backward()
        torch_optimizer.step()

    assert not torch.allclose(net.theta, initial, atol=1e-3)  # it trained
    torch.testing.assert_close(net.theta, flat(twin), rtol=1e-4, atol=1e-5)


def test_gradient_features_match_autograd() -> None:
    rng = np.random.default_rng(3)
    net = MLP(4, 6, rng)
    X = torch.from_numpy(rng.standard_normal((9, 4)).astype(np.float32))
    twin = autograd_twin(net)
    per_row = []
    for x in X:
        twin.zero_grad()
        twin(x[None]).sum().backward()
        per_row.append(flat_grad(twin))
    G = torch.stack(per_row)
    torch.testing.assert_close(net.squared_gradient_sum(X), G.square().sum(0), rtol=1e-5, atol=1e-6)
    inverse_z = torch.from_numpy(rng.uniform(0.1, 2, net.theta.numel()).astype(np.float32))
    torch.testing.assert_close(
        net.logit_gradients_squared(X, inverse_z),
        (G.square() * inverse_z).sum(1),
        rtol=1e-5,
        atol=1e-6,
    )


def flat_grad(twin: torch.nn.Sequential) -> torch.Tensor:
    W1, b1, W2, b2 = (p.grad for p in twin.parameters())
    return torch.cat([W1.T.flatten(), b1, W2.flatten(), b2])


def test_adamw_sets_negligible_weights_to_zero_before_they_turn_subnormal() -> None:
    """A weight no gradient reaches only shrinks under decoupled decay; left alone it enters
    float32's subnormal range (slow arithmetic). The trainer zeroes it first, once a call."""
    rng = np.random.default_rng(0)
    X = torch.from_numpy(rng.standard_normal((64, 3)).astype(np.float32))
    X[:, 2] = 0  # the weights from input 2 get no gradient
    y = (X[:, 0] > 0).float()
    net = MLP(3, 4, rng)
    net.W1[2] = 1.3e-38  # just above the subnormal range: 100 steps of x0.9 would cross it
    Trainer(lr=0.1, weight_decay=1.0, optimizer="adamw").fit(
        net, X, y, np.arange(64), 100, np.random.default_rng(1)
    )
    assert torch.equal(net.W1[2], torch.zeros(4))
    assert (net.W1[:2].abs() > 1e-30).all()  # the weights the data move are left alone
