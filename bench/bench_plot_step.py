"""Time one PLOT batch (decide + base training + clone training, batch 32) against buffer size.

    python bench/bench_plot_step.py            # the table
    python bench/bench_plot_step.py --regret   # also: regret with the fast vs a plain trainer
    python bench/bench_plot_step.py --only "the project's, PLOT"   # PLOT's rows, not plot_paper's

Rows: the project's trainer (hand-written gradients, fused Adam), the same without the fused
Adam kernel, and a plain torch loop (nn.Sequential + autograd + torch.optim.Adam), all at the
authors' budget of 100 base and 800 clone Adam steps of minibatch 32 (``plot_paper``); the
last rows are PLOT's default (100 clone steps, its screen a second base fit; epsilon = 1 makes
every batch train a clone), its round-1 default (no screen), round 17's bootstrap coin and
rounds 20-21's leverage count.
Features are Adult's (d = 108) when PLOT_DATA_DIR holds it, else Gaussian noise of that width.
"""

from __future__ import annotations

import argparse
import functools
import statistics
import time
from collections.abc import Callable
from typing import cast

import numpy as np
import torch

from service.policies import trainer as trainer_module
from service.policies.network import MLP
from service.policies.plot import PLOT
from service.policies.plot_paper import PaperPLOT
from service.policies.trainer import Trainer

# PLOT's default until round 7 of the study (docs/RESULTS.md): Adam's L2 on the base, no screen,
# the plain margin
ROUND_1_PLOT = functools.partial(
    PLOT,
    optimizer="adam",
    weight_decay=1e-4,
    screen_weight_decay=None,
    margin=6.0,
    margin_laplace=False,
)
# round 17's candidate: the coin from four bootstrap members, four more base fits per decide
BOOTSTRAP_PLOT = functools.partial(PLOT, coin="bootstrap")
# rounds 20 and 21's candidate: Laplace's margin over the labels like each applicant (a design of
# the screen's hidden features), at a margin of 2 from 53 labels on
LEVERAGE_PLOT = functools.partial(PLOT, margin_count="leverage", margin=2.0, margin_after=53)


class PlainTorchTrainer:
    """The textbook loop (autograd and ``torch.optim.Adam``), a duck-typed drop-in for
    ``service.policies.trainer.Trainer`` at the settings timed here (no options beyond them)."""

    def __init__(self, lr: float = 0.01, batch_size: int = 32):
        self.lr, self.batch_size = lr, batch_size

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
    ) -> None:
        # PLOT passes its clone anchor (None at the timed settings): refuse what is not timed
        assert anchor is None and anchor_weight == 0.0, "the plain loop has no anchor"
        d, h = net.n_features, net.hidden
        first, last = torch.nn.Linear(d, h), torch.nn.Linear(h, 1)
        module = torch.nn.Sequential(first, torch.nn.ReLU(), last)
        with torch.no_grad():
            first.weight.copy_(net.W1.T), first.bias.copy_(net.b1)
            last.weight.copy_(net.w2[None]), last.bias.copy_(net.b2)
        optimizer = torch.optim.Adam(module.parameters(), lr=self.lr)
        if isinstance(rows, int | np.integer):
            draws = rng.integers(0, int(rows), size=(steps, self.batch_size))
        else:
            draws = np.asarray(rows)[rng.integers(0, len(rows), size=(steps, self.batch_size))]
        for idx in torch.from_numpy(draws):
            losses = torch.nn.functional.binary_cross_entropy_with_logits(
                module(X[idx]).squeeze(1), y[idx], reduction="none"
            )
            loss = (losses * weight[idx]).mean() if weight is not None else losses.mean()
            optimizer.zero_grad()
            loss.backward()
            optimizer.step()
        with torch.no_grad():
            W1, b1, W2, b2 = (p.detach() for p in module.parameters())
            net.theta.copy_(torch.cat([W1.T.flatten(), b1, W2.flatten(), b2]))


def features() -> tuple[np.ndarray, np.ndarray, str]:
    try:
        from simulator.datasets import load_dataset

        adult = load_dataset("adult")
        return adult.X, adult.y, "adult"
    except FileNotFoundError:
        rng = np.random.default_rng(0)
        return (
            rng.standard_normal((48_842, 108)).astype(np.float32),
            rng.integers(0, 2, 48_842),
            "gaussian",
        )


def time_batches(
    policy: PLOT, X: np.ndarray, repeats: int, rng: np.random.Generator
) -> list[float]:
    times = []
    for _ in range(repeats):
        batch = X[rng.integers(0, len(X), size=32)]
        started = time.perf_counter()
        policy.decide(batch)
        times.append((time.perf_counter() - started) * 1000)
    return times


def main() -> None:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawTextHelpFormatter
    )
    parser.add_argument("--repeats", type=int, default=30)
    parser.add_argument("--threads", type=int, default=1)
    parser.add_argument("--regret", action="store_true", help="also compare regret of trainers")
    parser.add_argument("--only", help="time only the rows whose trainer name contains this")
    args = parser.parse_args()
    torch.set_num_threads(args.threads)
    X, y, source = features()
    rng = np.random.default_rng(0)
    print(
        f"features: {source}, d = {X.shape[1]}; torch threads {args.threads}; "
        f"{args.repeats} batches per cell; epsilon = 1 so every batch trains the clone\n"
    )
    print("| trainer | labelled rows | median ms / PLOT batch | p90 ms | clone trained |")
    print("|---|---|---|---|---|")
    fused = dict(trainer_module._FUSED)
    unfused = dict.fromkeys(fused)
    variants: list[tuple[str, dict, bool, Callable[..., PLOT]]] = [
        ("hand-written gradients + fused Adam (the project's)", fused, False, PaperPLOT),
        ("hand-written gradients + in-place Adam ops", unfused, False, PaperPLOT),
        ("plain torch: autograd + torch.optim.Adam", fused, True, PaperPLOT),
        ("the project's, PLOT's default (AdamW base, screen, 100 clone steps)", fused, False, PLOT),
        ("the project's, PLOT's round-1 default (no screen, 100 clone steps)", fused, False,
         ROUND_1_PLOT),
        ("the project's, PLOT with coin=bootstrap (4 members, round 17)", fused, False,
         BOOTSTRAP_PLOT),
        ("the project's, PLOT with the leverage count (margin 2, rounds 20-21)", fused, False,
         LEVERAGE_PLOT),
    ]  # fmt: skip
    for name, adam_kernels, plain, policy_class in variants:
        if args.only and args.only not in name:
            continue
        trainer_module._FUSED.update(adam_kernels)
        for n_labelled in (1_000, 10_000, 60_000):
            # epsilon = 1: the clone is trained every batch (the worst case, and the timed one)
            policy = policy_class(X.shape[1], epsilon=1.0, seed=0)
            if plain:
                policy._trainer = policy._clone_trainer = cast(Trainer, PlainTorchTrainer())
            rows = rng.integers(0, len(X), size=n_labelled)
            policy.learn(X[rows], y[rows])
            repeats = max(3, args.repeats // 6) if plain else args.repeats
            time_batches(policy, X, 2, rng)  # warm-up
            times = time_batches(policy, X, repeats, rng)
            trained = policy._optimistic_model is not policy._model
            print(
                f"| {name} | {n_labelled:,} | {statistics.median(times):.1f} "
                f"| {np.percentile(times, 90):.1f} | {trained} |",
                flush=True,
            )
    trainer_module._FUSED.update(fused)
    if args.regret:
        regret_check()


def regret_check(seeds: int = 3, steps: int = 200) -> None:
    """Same protocol, same seeds, both trainers: regret should agree within seed noise."""
    from simulator.baseline import fit_baseline
    from simulator.clients import LocalClient
    from simulator.datasets import load_dataset
    from simulator.protocol import Episode, run_episode

    adult = load_dataset("adult")
    baseline = fit_baseline(adult)
    print(f"\nregret on adult, T = {steps}, B = 32, plot_paper, seeds 0..{seeds - 1}\n")
    print("| trainer | regret per seed | mean |")
    print("|---|---|---|")
    for trainer in ("fast", "plain torch"):
        regrets = []
        for seed in range(seeds):
            policy = PaperPLOT(adult.n_features, seed=seed)
            if trainer != "fast":
                policy._trainer = policy._clone_trainer = cast(Trainer, PlainTorchTrainer())
            record = run_episode(LocalClient(policy), adult, baseline, Episode(steps, 32, seed))
            regrets.append(record["regret"])
        print(
            f"| {trainer} | {', '.join(f'{r:.0f}' for r in regrets)} | {np.mean(regrets):.1f} |",
            flush=True,
        )


if __name__ == "__main__":
    main()
