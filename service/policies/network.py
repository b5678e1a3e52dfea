"""The one network every policy uses: input -> ``hidden`` ReLU units -> one logit.

The parameters live in one flat float32 tensor, ``theta``, with ``W1``, ``b1``, ``w2`` and ``b2``
as views into it. One flat tensor lets the trainer update everything with a single fused Adam
kernel, and lets a clone or a checkpoint be a single copy.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
import torch


class MLP:
    """A one-hidden-layer ReLU network with a scalar logit output.

    ``f(x) = w2 . relu(W1^T x + b1) + b2``; the probability of repayment is ``sigmoid(f(x))``.

    Parameters
    ----------
    n_features
        Input dimension ``d``.
    hidden
        Number of ReLU units (40 in the paper, section 4).
    rng
        Generator for the initial weights (PyTorch's ``nn.Linear`` rule:
        ``U(-1/sqrt(fan_in), 1/sqrt(fan_in))``).

    Examples
    --------
    >>> import numpy as np, torch
    >>> net = MLP(n_features=3, hidden=40, rng=np.random.default_rng(0))
    >>> net.theta.numel()  # 3*40 + 40 + 40 + 1
    201
    >>> net.logits(torch.zeros(2, 3)).shape
    torch.Size([2])
    """

    def __init__(self, n_features: int, hidden: int, rng: np.random.Generator | None = None):
        self.n_features = n_features
        self.hidden = hidden
        self.theta = torch.zeros(n_features * hidden + 2 * hidden + 1)
        if rng is not None:
            bound_in, bound_hidden = 1 / np.sqrt(n_features), 1 / np.sqrt(hidden)
            sizes = [(n_features * hidden + hidden, bound_in), (hidden + 1, bound_hidden)]
            init = np.concatenate([rng.uniform(-b, b, size=k) for k, b in sizes])
            self.theta.copy_(torch.from_numpy(init.astype(np.float32)))

    # Views into theta; recomputed on access so a replaced theta can never go stale.
    @property
    def W1(self) -> torch.Tensor:
        d, h = self.n_features, self.hidden
        return self.theta[: d * h].view(d, h)

    @property
    def b1(self) -> torch.Tensor:
        d, h = self.n_features, self.hidden
        return self.theta[d * h : d * h + h]

    @property
    def w2(self) -> torch.Tensor:
        d, h = self.n_features, self.hidden
        return self.theta[d * h + h : d * h + 2 * h]

    @property
    def b2(self) -> torch.Tensor:
        return self.theta[-1:]

    def clone(self) -> MLP:
        """A new network with a copy of these weights (and nothing else)."""
        twin = MLP(self.n_features, self.hidden)
        twin.theta.copy_(self.theta)
        return twin

    @torch.no_grad()
    def hidden_features(self, X: torch.Tensor) -> torch.Tensor:
        """``relu(W1^T x + b1)`` for each row of ``X``, shape ``(n, hidden)``."""
        return torch.addmm(self.b1, X, self.W1).clamp_min_(0)

    @torch.no_grad()
    def logits(self, X: torch.Tensor) -> torch.Tensor:
        """``f(x)`` for each row of ``X``, shape ``(n,)``."""
        return torch.addmv(self.b2, self.hidden_features(X), self.w2)

    @torch.no_grad()
    def occluded_logits(
        self, X: torch.Tensor, reference: torch.Tensor, groups: Sequence[Sequence[int]]
    ) -> torch.Tensor:
        """``f(x with x_c := r_c for each c in groups[g])`` per row and group: ``(n, k)``.

        Moving a group of inputs to the reference shifts only the first layer's
        pre-activations, by ``sum_{c in g} (r_c - x_c) W1[c]``. So the ``n x k`` moved rows need
        no forward pass of their own: their cost is ``n d hidden``, linear in the inputs (a
        forward pass of every moved row costs ``n k d hidden``: 784 pixels made it twice a
        PLOT step). Equal to ``logits`` of the moved rows up to float rounding.
        """
        n, k = len(X), len(groups)
        columns = torch.tensor([c for group in groups for c in group], dtype=torch.long)
        group_of = torch.tensor(
            [g for g, group in enumerate(groups) for _ in group], dtype=torch.long
        )
        pre = torch.addmm(self.b1, X, self.W1)  # (n, h)
        shift = (reference[columns] - X[:, columns])[:, :, None] * self.W1[columns]  # (n, c, h)
        moved = torch.zeros(n, k, self.hidden).index_add_(1, group_of, shift)
        hidden = moved.add_(pre[:, None, :]).clamp_min_(0)
        return torch.matmul(hidden, self.w2).add_(self.b2)

    @torch.no_grad()
    def logit_gradients_squared(self, X: torch.Tensor, inverse_z: torch.Tensor) -> torch.Tensor:
        """``sum_k g_k(x)^2 * inverse_z_k`` per row, with ``g(x) = d f(x) / d theta``.

        Computed without materialising the ``(n, |theta|)`` gradient matrix: for ``W1`` the
        gradient is the outer product ``x a^T`` with ``a = w2 * 1[pre > 0]``, so its weighted
        squared norm is ``(x^2)^T Zinv_W1 (a^2)``.
        """
        d, h = self.n_features, self.hidden
        inv_W1 = inverse_z[: d * h].view(d, h)
        inv_b1 = inverse_z[d * h : d * h + h]
        inv_w2 = inverse_z[d * h + h : d * h + 2 * h]
        inv_b2 = inverse_z[-1]
        pre = torch.addmm(self.b1, X, self.W1)
        hidden = pre.clamp_min(0)
        a_sq = ((pre > 0) * self.w2).square()
        return (
            ((X.square() @ inv_W1) * a_sq).sum(1)
            + a_sq @ inv_b1
            + hidden.square() @ inv_w2
            + inv_b2
        )

    @torch.no_grad()
    def squared_gradient_sum(self, X: torch.Tensor) -> torch.Tensor:
        """``sum_rows g(x)^2`` elementwise, ``g(x) = d f(x) / d theta``, shape ``(|theta|,)``.

        For ``W1`` the per-row gradient is ``x a^T`` (``a = w2 * 1[pre > 0]``), so the sum of its
        squares is ``(X^2)^T (A^2)``; no ``(n, |theta|)`` matrix is formed.
        """
        pre = torch.addmm(self.b1, X, self.W1)
        a_sq = ((pre > 0) * self.w2).square()
        return torch.cat(
            [
                (X.square().T @ a_sq).flatten(),
                a_sq.sum(0),
                pre.clamp_min(0).square().sum(0),
                torch.tensor([float(len(X))]),
            ]
        )
