"""The one trainer every policy shares: Adam on weighted binary cross-entropy, a fixed number of
minibatch steps per call, warm-started from the network's current weights.

Why hand-written gradients: the network is tiny (d x 40 x 1), so a step of autograd plus
``torch.optim.Adam`` spends almost all its time in framework overhead (graph building, per-tensor
optimizer bookkeeping). Here one step is eleven tensor operations on preallocated buffers, and the
Adam update of the flat parameter vector is one fused kernel. ``bench/bench_plot_step.py`` times
them side by side, and ``tests/policies/test_network.py`` checks the gradients against autograd
and the update against ``torch.optim.Adam``.

For a minibatch ``(x_i, y_i, w_i)``, ``i = 1..m``, the loss and its gradients are

    L = (1/m) sum_i w_i * BCE(f(x_i), y_i)
    dL/df_i = w_i (sigmoid(f_i) - y_i) / m =: delta_i    (f_i + o_i with an offset o)
    dL/dw2 = H^T delta,    dL/db2 = sum_i delta_i,          H = relu(X W1 + b1)
    dL/dW1 = X^T D,        dL/db1 = sum_i D_i,              D = (delta w2^T) * 1[X W1 + b1 > 0]
"""

from __future__ import annotations

from collections.abc import Callable, Iterator

import numpy as np
import torch

from service.policies.errors import ParameterError
from service.policies.network import MLP

# torch.optim.Adam(fused=True) and AdamW(fused=True) call these kernels; they are there on the
# pinned torch (2.13), and the plain in-place update below is the same arithmetic for a torch that
# lacks them.
_FUSED = {
    "adam": getattr(torch, "_fused_adam_", None),
    "adamw": getattr(torch, "_fused_adamw_", None),
}
OPTIMIZERS = tuple(_FUSED)
_NEGLIGIBLE = 1e-30  # a weight below this is 0 for AdamW's decay (see Trainer.fit)
_DRAW_CHUNK = 256  # steps of minibatch indices drawn per generator call


class Trainer:
    """Minibatch Adam for :class:`MLP`, fresh optimizer state at every call.

    Parameters
    ----------
    lr
        Adam learning rate (0.01 in the authors' code).
    batch_size
        Minibatch size (32).
    betas, eps
        Adam's moment decay rates and denominator guard (PyTorch's defaults).
    weight_decay
        ``lambda``, the weight decay (0: none, the authors' setting). It keeps the network's
        logits from running off to +-infinity on data it can memorise. How it acts depends on
        ``optimizer``.
    optimizer
        ``"adam"``: the decay is an L2 penalty added to the gradient, ``g <- g + lambda theta``,
        before Adam's moments, as ``torch.optim.Adam(weight_decay=...)`` does. Adam then divides
        it by each weight's own gradient scale, so a weight the data barely move (a rare
        one-hot column, a faint pixel) is pulled to zero at the full step ``lr``, whatever the
        weight's use. ``"adamw"``: decoupled weight decay (Loshchilov and Hutter, 2019), as
        ``torch.optim.AdamW`` does: every step first shrinks every weight by the same factor,
        ``theta <- (1 - lr lambda) theta``, then takes Adam's step on the loss alone, so the
        pull is proportional to the weight and the same for every weight. Needs
        ``lr (lambda + prior) <= 1``, or a step would flip the weights' signs.
    prior
        ``lambda`` of a fixed Gaussian prior ``theta ~ N(0, I / lambda)`` (0: none). The MAP
        objective ``sum_i w_i BCE_i + (lambda / 2) |theta|^2``, divided by the ``n`` rows of a
        call so that its minibatch estimate is the loss above, is an L2 of ``lambda / n``: each
        call adds ``lambda / n`` to ``weight_decay``, ``n`` its ``rows`` and ``pinned`` rows.
        Strong while the rows are few, fading as they accumulate.
    decay_name
        The caller's name for ``weight_decay`` (PLOT's clone: ``"clone_weight_decay"``), the
        field a refusal of AdamW's rule names (:class:`~service.policies.errors.ParameterError`).

    A call may also pull the weights toward a fixed point ``theta_0`` instead of toward zero
    (``fit(..., anchor=theta_0, anchor_weight=mu)``): the proximal term
    ``(mu / 2) |theta - theta_0|^2`` of the loss adds ``mu (theta - theta_0)`` to the gradient,
    on top of the L2. PLOT's ``clone_anchor`` uses it to keep the clone near its base model.

    Examples
    --------
    >>> import numpy as np, torch
    >>> from service.policies.network import MLP
    >>> rng = np.random.default_rng(0)
    >>> X = torch.from_numpy(rng.standard_normal((256, 2)).astype(np.float32))
    >>> y = (X[:, 0] > 0).float()
    >>> net = MLP(2, 8, rng)
    >>> Trainer(lr=0.05).fit(net, X, y, rows=np.arange(256), steps=300, rng=rng)
    >>> float(((net.logits(X) >= 0).float() == y).float().mean()) > 0.95
    True

    Notes
    -----
    A fresh optimizer per call follows the authors' code (their Adam moments do not carry over
    from batch to batch); the weights do carry over, so each call continues the last fit.
    """

    def __init__(
        self,
        lr: float = 0.01,
        batch_size: int = 32,
        betas: tuple[float, float] = (0.9, 0.999),
        eps: float = 1e-8,
        weight_decay: float = 0.0,
        prior: float = 0.0,
        optimizer: str = "adam",
        decay_name: str = "weight_decay",
    ):
        if optimizer not in OPTIMIZERS:
            raise ValueError(f"optimizer must be one of {list(OPTIMIZERS)}, got {optimizer!r}")
        if optimizer == "adamw" and lr * (weight_decay + prior) > 1:
            raise ParameterError(
                f"with optimizer 'adamw', lr x (weight_decay + prior) must be <= 1, got "
                f"{lr} x {weight_decay + prior:g}: a step would shrink the weights past zero",
                "lr",
                decay_name,
                "prior",
                "optimizer",
            )
        self.lr = lr
        self.batch_size = batch_size
        self.betas = betas
        self.eps = eps
        self.weight_decay = weight_decay
        self.prior = prior
        self.optimizer = optimizer

    @torch.no_grad()
    def fit(
        self,
        net: MLP,
        X: torch.Tensor,
        y: torch.Tensor,
        rows: np.ndarray,
        steps: int,
        rng: np.random.Generator,
        weight: torch.Tensor | None = None,
        anchor: torch.Tensor | None = None,
        anchor_weight: float = 0.0,
        offset: Callable[[torch.Tensor], torch.Tensor] | None = None,
        pinned: np.ndarray | None = None,
        pinned_draws: int = 0,
    ) -> None:
        """Run ``steps`` Adam steps on minibatches drawn uniformly with replacement (but for
        ``pinned`` rows, which fill a fixed number of slots).

        Parameters
        ----------
        net
            Trained in place.
        X, y, weight
            Storage tensors of shape ``(N, d)``, ``(N,)``, ``(N,)``; only ``rows`` of them are
            used, so a caller can train on a prefix or a subset without copying.
        rows
            The indices of the rows to train on (``np.arange(n)`` for the first ``n``).
        steps
            Number of Adam steps.
        rng
            Draws the minibatch indices, so a seeded policy trains reproducibly.
        weight
            Per-row loss weights, or None for all ones.
        anchor, anchor_weight
            ``theta_0`` and ``mu`` of a proximal term ``(mu / 2) |theta - theta_0|^2``: each
            step adds ``mu (theta - theta_0)`` to the gradient before the Adam update, besides
            the L2's ``lambda theta``. None or ``mu = 0``: no such term. ``anchor`` is a flat
            weight vector like ``net.theta`` and is only read.
        offset
            A function of a minibatch's rows ``(m, d)`` giving logits ``o(x)`` of shape
            ``(m,)`` to add to the network's, or None: the loss is then that of
            ``f(x_i) + o(x_i)``, so the network fits what ``o`` leaves unexplained (PLOT's
            bootstrap members: their fixed random prior functions). Computed on each minibatch,
            always of ``batch_size`` rows, so a row's offset does not depend on which rows
            were learnt with it (a cache filled as rows arrive would round differently after a
            restart that puts them back at once).
        pinned, pinned_draws
            Rows drawn exactly ``pinned_draws`` times each over the call, whatever ``len(rows)``,
            in minibatch slots drawn uniformly without replacement (the other slots draw from
            ``rows`` as without them; at most every slot is pinned). None or 0: none, and the
            generator's stream is as without the arguments. PLOT's ``pseudo_draws``: its pseudo
            rows, which a uniform draw reaches about ``steps batch_size / len(rows)`` times.
        """
        if steps <= 0:
            return
        m, (beta1, beta2) = self.batch_size, self.betas
        # the L2 of this call: the constant one, plus the fixed prior's lambda / n
        # the rows the loss is a mean over: the pinned ones count too, as when drawn uniformly
        n_rows = len(rows) + (len(pinned) if pinned is not None and pinned_draws > 0 else 0)
        weight_decay = self.weight_decay + self.prior / n_rows if self.prior else self.weight_decay
        # the proximal pull mu (theta - theta_0), as mu theta - (mu theta_0), the latter once
        scaled_anchor = anchor * anchor_weight if anchor is not None and anchor_weight else None
        fused, decoupled = _FUSED[self.optimizer], self.optimizer == "adamw"

        d, h = net.n_features, net.hidden
        theta = net.theta
        if decoupled and weight_decay:
            # A weight the data never move (an input that is always 0) only shrinks, by
            # (1 - lr lambda) a step, into float32's subnormal range, where x86 arithmetic is
            # many times slower (MNIST's blank pixels: runs several times longer). Below 1e-30 a
            # weight moves no logit, so it is set to exactly 0, where the shrink keeps it. Once
            # a call: a call shrinks by (1 - lr lambda)^steps, far from the 1e-8 that takes
            # 1e-30 below 1.2e-38 unless lr lambda steps > 18.
            theta.masked_fill_(theta.abs() < _NEGLIGIBLE, 0.0)
        W1, b1, w2, b2 = net.W1, net.b1, net.w2, net.b2
        grad = torch.zeros_like(theta)
        grad_W1, grad_b1 = grad[: d * h].view(d, h), grad[d * h : d * h + h]
        grad_w2, grad_b2 = grad[d * h + h : d * h + 2 * h], grad[-1:]
        exp_avg, exp_avg_sq = torch.zeros_like(theta), torch.zeros_like(theta)
        step_count = torch.zeros(())
        denom = torch.empty_like(theta)
        xb, yb, wb = torch.empty(m, d), torch.empty(m), torch.empty(m)
        pre, hidden, delta_hidden, delta = (
            torch.empty(m, h),
            torch.empty(m, h),
            torch.empty(m, h),
            torch.empty(m),
        )

        draws = _minibatch_indices(rows, steps, m, rng, pinned=pinned, pinned_draws=pinned_draws)
        for step, idx in enumerate(draws):
            torch.index_select(X, 0, idx, out=xb)
            torch.index_select(y, 0, idx, out=yb)
            # forward: pre = X W1 + b1, H = relu(pre), f = H w2 + b2
            torch.addmm(b1, xb, W1, out=pre)
            torch.clamp_min(pre, 0, out=hidden)
            torch.addmv(b2, hidden, w2, out=delta)
            if offset is not None:
                delta.add_(offset(xb))
            # delta = w * (sigmoid(f + o) - y) / m
            delta.sigmoid_().sub_(yb).mul_(1 / m)
            if weight is not None:
                delta.mul_(torch.index_select(weight, 0, idx, out=wb))
            # backward
            torch.mv(hidden.t(), delta, out=grad_w2)
            torch.sum(delta, 0, keepdim=True, out=grad_b2)
            torch.mul(delta[:, None], w2, out=delta_hidden).mul_(pre > 0)
            torch.mm(xb.t(), delta_hidden, out=grad_W1)
            torch.sum(delta_hidden, 0, out=grad_b1)
            if scaled_anchor is not None:  # g <- g + mu (theta - theta_0), either update below
                grad.add_(theta, alpha=anchor_weight).sub_(scaled_anchor)
            # Adam: m <- b1 m + (1-b1) g; v <- b2 v + (1-b2) g^2;
            #       theta <- theta - lr / (1-b1^t) * m / (sqrt(v / (1-b2^t)) + eps)
            # (AdamW first theta <- (1 - lr lambda) theta; Adam adds lambda theta to g)
            step_count += 1
            if fused is not None:
                fused(
                    [theta],
                    [grad],
                    [exp_avg],
                    [exp_avg_sq],
                    [],
                    [step_count],
                    lr=self.lr,
                    beta1=beta1,
                    beta2=beta2,
                    weight_decay=weight_decay,
                    eps=self.eps,
                    amsgrad=False,
                    maximize=False,
                )
            else:
                t = step + 1
                if weight_decay and decoupled:
                    theta.mul_(1 - self.lr * weight_decay)
                elif weight_decay:
                    grad.add_(theta, alpha=weight_decay)
                exp_avg.lerp_(grad, 1 - beta1)
                exp_avg_sq.mul_(beta2).addcmul_(grad, grad, value=1 - beta2)
                torch.sqrt(exp_avg_sq, out=denom).div_((1 - beta2**t) ** 0.5).add_(self.eps)
                theta.addcdiv_(exp_avg, denom, value=-self.lr / (1 - beta1**t))


def _minibatch_indices(
    rows: np.ndarray,
    steps: int,
    batch_size: int,
    rng: np.random.Generator,
    pinned: np.ndarray | None = None,
    pinned_draws: int = 0,
) -> Iterator[torch.Tensor]:
    """Each step's row indices, drawn a chunk of steps at a time: one generator call per chunk
    (the same stream as one call for all steps) and bounded memory for any step count.

    With ``pinned`` (see ``Trainer.fit``), its ``pinned_draws`` copies of each row fill slots
    drawn uniformly without replacement among all the call's (:func:`_pinned_copies`); each
    chunk's pinned slots are drawn just before its indices, so the indices' memory stays one
    chunk's (the copies' is bounded by ``pinned_draws``' domain, service/params.py)."""
    rows = np.asarray(rows, dtype=np.int64)
    shapes = [
        (min(_DRAW_CHUNK, steps - start), batch_size) for start in range(0, steps, _DRAW_CHUNK)
    ]
    fill, per_chunk = _pinned_copies([a * b for a, b in shapes], rng, pinned, pinned_draws)
    offset = 0
    for shape, count in zip(shapes, per_chunk, strict=True):
        size, slots = shape[0] * shape[1], None
        if count:
            # one chunk: a permutation of its slots, the stream round 19's records were drawn
            # with; several: a choice, which needs memory only for the chosen slots
            one = len(shapes) == 1
            slots = rng.permutation(size)[:count] if one else rng.choice(size, count, replace=False)
        idx = rows[rng.integers(0, len(rows), size=shape)]
        if slots is not None:
            idx.reshape(-1)[slots] = fill[offset : offset + count]
            offset += count
        yield from torch.from_numpy(idx)


def _pinned_copies(
    chunk_slots: list[int], rng: np.random.Generator, pinned: np.ndarray | None, draws: int
) -> tuple[np.ndarray, list[int]]:
    """The pinned rows' copies in the order they fill the chunks, and how many fall in each
    chunk (multivariate hypergeometric over the chunks' slots, the copies in random order);
    no copies without pinned rows. At most every slot is pinned: then which rows lose a copy
    is drawn too."""
    if pinned is None or not len(pinned) or draws <= 0:
        return np.empty(0, np.int64), [0] * len(chunk_slots)
    total = sum(chunk_slots)
    # no more copies than there are slots: a huge pinned_draws costs no memory
    copies = np.tile(np.asarray(pinned, dtype=np.int64), min(draws, -(-total // len(pinned))))
    if len(chunk_slots) == 1:
        fill = rng.permutation(copies)[:total] if len(copies) > total else copies
        return fill, [len(fill)]
    fill = rng.permutation(copies)[:total]
    return fill, rng.multivariate_hypergeometric(chunk_slots, len(fill)).tolist()
