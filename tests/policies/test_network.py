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


@pytest.mark.parametrize("fused", [True, False])
@pytest.mark.parametrize("weighted", [False, True])
@pytest.mark.parametrize(
    ("optimizer", "weight_decay"), [("adam", 0.0), ("adam", 0.3), ("adamw", 3.0)]
)
def test_training_matches_autograd_and_torch_adam(
    weighted: bool, fused: bool, optimizer: str, weight_decay: float, monkeypatch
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
        net, X, y, np.arange(n), steps, np.random.default_rng(1), weight=weight
    )

    torch_optimizer = TORCH_OPTIMIZERS[optimizer](
        twin.parameters(), lr=0.01, weight_decay=weight_decay
    )
    for idx in draws:
        idx = torch.from_numpy(idx)
        losses = torch.nn.functional.binary_cross_entropy_with_logits(
            twin(X[idx]).squeeze(1), y[idx], reduction="none"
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
