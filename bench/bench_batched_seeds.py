"""What training several seeds' networks in one batched set of tensor ops would save, and what
it would cost in reproducibility: the lead issue 8 gave for a grid of at most 15 minutes.

    python bench/bench_batched_seeds.py [--seeds 5] [--repeats 20]

K networks (d = 108, Adult's width, 40 hidden units) each take one base-model fit (100 steps of
minibatch 32, AdamW 0.1, PLOT's default) on their own rows and minibatches:

- separately: K calls of the project's :class:`~service.policies.trainer.Trainer`;
- batched: the same arithmetic on stacked ``(K, ...)`` tensors (``baddbmm``/``bmm`` and one
  fused AdamW over the K weight vectors), a prototype written here, not in the product.

It prints the median ms per fit of all K both ways, and whether the batched weights equal the
separate ones bit for bit. They must, for a batched grid to record the decisions that the
server and a single run make for the same seed.
"""

from __future__ import annotations

import argparse
import statistics
import time

import numpy as np
import torch

from service.policies.network import MLP
from service.policies.trainer import Trainer, _minibatch_indices

D, HIDDEN, ROWS, STEPS, BATCH, LR, DECAY = 108, 40, 5_000, 100, 32, 0.01, 0.1


def separate(nets: list[MLP], data: list[tuple[torch.Tensor, torch.Tensor]], seed: int) -> None:
    trainer = Trainer(lr=LR, batch_size=BATCH, weight_decay=DECAY, optimizer="adamw")
    for k, (net, (X, y)) in enumerate(zip(nets, data, strict=True)):
        trainer.fit(net, X, y, np.arange(ROWS), STEPS, np.random.default_rng(seed + k))


@torch.no_grad()
def batched(nets: list[MLP], data: list[tuple[torch.Tensor, torch.Tensor]], seed: int) -> None:
    """Trainer.fit's step for K networks at once (no prior, anchor or weights: the default)."""
    K, m = len(nets), BATCH
    theta = torch.stack([net.theta for net in nets])  # (K, P)
    P = theta.shape[1]
    W1 = theta[:, : D * HIDDEN].view(K, D, HIDDEN)
    b1 = theta[:, D * HIDDEN : D * HIDDEN + HIDDEN].view(K, 1, HIDDEN)
    w2 = theta[:, D * HIDDEN + HIDDEN : D * HIDDEN + 2 * HIDDEN].view(K, HIDDEN, 1)
    b2 = theta[:, -1:].view(K, 1, 1)
    grad = torch.zeros(K, P)
    grad_W1 = grad[:, : D * HIDDEN].view(K, D, HIDDEN)
    grad_b1 = grad[:, D * HIDDEN : D * HIDDEN + HIDDEN]
    grad_w2 = grad[:, D * HIDDEN + HIDDEN : D * HIDDEN + 2 * HIDDEN].view(K, HIDDEN, 1)
    grad_b2 = grad[:, -1:]
    exp_avg, exp_avg_sq, step_count = torch.zeros(K, P), torch.zeros(K, P), torch.zeros(())
    X = torch.stack([x for x, _ in data])
    y = torch.stack([labels for _, labels in data])
    streams = [
        _minibatch_indices(np.arange(ROWS), STEPS, m, np.random.default_rng(seed + k))
        for k in range(K)
    ]
    # preallocated, as Trainer.fit's are
    idx, xb, yb = torch.empty(K, m, dtype=torch.int64), torch.empty(K, m, D), torch.empty(K, m)
    pre, hidden = torch.empty(K, m, HIDDEN), torch.empty(K, m, HIDDEN)
    delta_hidden, delta = torch.empty(K, m, HIDDEN), torch.empty(K, m, 1)
    for indices in zip(*streams, strict=True):
        torch.stack(indices, out=idx)
        torch.gather(X, 1, idx[:, :, None].expand(K, m, D), out=xb)
        torch.gather(y, 1, idx, out=yb)
        torch.baddbmm(b1, xb, W1, out=pre)
        torch.clamp_min(pre, 0, out=hidden)
        torch.baddbmm(b2, hidden, w2, out=delta)
        delta.sigmoid_().sub_(yb[:, :, None]).mul_(1 / m)  # (K, m, 1)
        torch.bmm(hidden.transpose(1, 2), delta, out=grad_w2)
        torch.sum(delta[:, :, 0], 1, keepdim=True, out=grad_b2)
        torch.mul(delta, w2.transpose(1, 2), out=delta_hidden).mul_(pre > 0)
        torch.bmm(xb.transpose(1, 2), delta_hidden, out=grad_W1)
        torch.sum(delta_hidden, 1, out=grad_b1)
        step_count += 1
        torch._fused_adamw_(
            [theta.view(-1)],
            [grad.view(-1)],
            [exp_avg.view(-1)],
            [exp_avg_sq.view(-1)],
            [],
            [step_count],
            lr=LR,
            beta1=0.9,
            beta2=0.999,
            weight_decay=DECAY,
            eps=1e-8,
            amsgrad=False,
            maximize=False,
        )
    for net, row in zip(nets, theta, strict=True):
        net.theta.copy_(row)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--seeds", type=int, default=5, help="K, the networks trained (5)")
    parser.add_argument("--repeats", type=int, default=20, help="timed fits each way (20)")
    args = parser.parse_args()
    torch.set_num_threads(1)  # as the server and each grid worker run
    rng = np.random.default_rng(0)
    print(f"K networks {D} x {HIDDEN} x 1, one fit each ({STEPS} AdamW steps of {BATCH} rows)")
    print(f"on {ROWS:,} rows; median over {args.repeats} fits, torch {torch.__version__}\n")
    print("| K | separate, ms | batched, ms | speed-up | batched weights equal separate |")
    print("|---|---|---|---|---|")
    for K in range(1, args.seeds + 1):
        data = [
            (
                torch.from_numpy(rng.normal(size=(ROWS, D)).astype(np.float32)),
                torch.from_numpy((rng.random(ROWS) < 0.3).astype(np.float32)),
            )
            for _ in range(K)
        ]
        start = [MLP(D, HIDDEN, np.random.default_rng(k)) for k in range(K)]
        times: dict[str, list[float]] = {"separate": [], "batched": []}
        for repeat in range(args.repeats + 2):  # two warm-ups
            for name, fit in (("separate", separate), ("batched", batched)):
                nets = [net.clone() for net in start]
                began = time.perf_counter()
                fit(nets, data, seed=repeat)
                if repeat >= 2:
                    times[name].append(1000 * (time.perf_counter() - began))
        one, other = [net.clone() for net in start], [net.clone() for net in start]
        separate(one, data, seed=0)
        batched(other, data, seed=0)
        apart = max(float((a.theta - b.theta).abs().max()) for a, b in zip(one, other, strict=True))
        alone, together = statistics.median(times["separate"]), statistics.median(times["batched"])
        verdict = "yes" if apart == 0 else f"no (largest difference {apart:.1e})"
        print(f"| {K} | {alone:.1f} | {together:.1f} | {alone / together:.2f}x | {verdict} |")


if __name__ == "__main__":
    main()
