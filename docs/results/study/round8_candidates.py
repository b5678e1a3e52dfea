"""Round 8: do the pseudo-label candidates' repayers and defaulters differ in what PLOT sees?

    PLOT_DATA_DIR=../shared/datasets python docs/results/study/round8_candidates.py \
        --dataset mnist --seed 127 --steps 1000
    python docs/results/study/round8_candidates.py --dataset trap

A *candidate* is an applicant the default PLOT may pseudo-label before its coin is tossed: a
base reject whose screen logit is within the margin, ``f_base(x) < 0`` and
``-kappa <= f_screen(x) < 0``. For every candidate of a run of the default ``plot`` (cold start,
i.i.d. batches of 32, outcomes at once, as ``bench/pseudo_label_anatomy.py``; ``trap``: the XOR
trap of ``simulator.xor_figure.run_trap``, seeds 0-4, 45 batches of 50 steps) this prints, per
true label, the 5/25/50/75/95th percentiles of its base logit, its screen logit and its distance
to the nearest labelled applicant (the policy's buffer, before the batch is learnt). If the
labels differ in none of them, no rule built on them can aim the optimism.
"""

from __future__ import annotations

import argparse
from typing import Any

import numpy as np
import torch
from tqdm import tqdm

from service.policies import make_policy
from service.policies.plot import PLOT
from simulator.datasets import load_dataset

QUANTILES = (5, 25, 50, 75, 95)


def record_candidates(policy: PLOT, labels_of: dict[bytes, int], out: list[tuple]) -> None:
    """Wrap ``policy._decide`` to append ``(label, base, screen, distance)`` per candidate."""
    decide = policy._decide
    assert policy._screen is not None

    def traced(X: torch.Tensor) -> Any:
        base, screen = policy._model.logits(X), policy._screen.logits(X)  # type: ignore[union-attr]
        # the pseudo set's own rule, before the coin
        candidate = policy._pseudo_candidates(X, base, screen)
        if candidate.any() and policy._buffer.n:
            distance = torch.cdist(X[candidate], policy._buffer.labelled_X).min(1).values
            for x, b, s, d in zip(
                X[candidate].numpy(),
                base[candidate].tolist(),
                screen[candidate].tolist(),
                distance.tolist(),
                strict=True,
            ):
                out.append((labels_of[x.tobytes()], b, s, d))
        return decide(X)

    policy._decide = traced  # type: ignore[method-assign]


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--dataset", default="mnist", help="adult, bank, mnist or trap")
    parser.add_argument("--seed", type=int, default=127)
    parser.add_argument("--steps", type=int, default=1000)
    args = parser.parse_args()
    torch.set_num_threads(1)
    out: list[tuple] = []
    if args.dataset == "trap":
        import simulator.xor_figure as xor_figure

        make = xor_figure.make_policy
        for seed in range(5):
            dataset = xor_figure.load_xor(seed=seed)
            labels_of = {x.tobytes(): int(y) for x, y in zip(dataset.X, dataset.y, strict=True)}

            def traced_make(*a: Any, labels_of: dict = labels_of, **k: Any) -> Any:
                policy = make(*a, **k)
                assert isinstance(policy, PLOT)
                record_candidates(policy, labels_of, out)
                return policy

            xor_figure.make_policy = traced_make
            xor_figure.run_trap("plot", seed, batches=45, steps=50)
        xor_figure.make_policy = make
        title = "XOR trap, seeds 0-4, 45 batches"
    else:
        dataset = load_dataset(args.dataset)
        labels_of = {x.tobytes(): int(y) for x, y in zip(dataset.X, dataset.y, strict=True)}
        policy = make_policy("plot", dataset.n_features, seed=args.seed)
        assert isinstance(policy, PLOT)
        record_candidates(policy, labels_of, out)
        rng = np.random.default_rng(args.seed)
        for _ in tqdm(range(args.steps), desc=args.dataset, leave=False):
            rows = rng.integers(0, len(dataset.y), size=32)
            decisions = policy.decide(dataset.X[rows])
            accepted = rows[decisions.accept]
            policy.learn(dataset.X[accepted], dataset.y[accepted])
        title = f"{args.dataset}, seed {args.seed}, T = {args.steps}"
    table = np.array(out)
    print(f"{title}: candidates (base rejects within the margin on the screen), percentiles")
    print(f"{QUANTILES} of each column")
    print("| label | candidates | base logit | screen logit | distance to the labelled data |")
    print("|---|---|---|---|---|")
    for label, name in ((1, "repayers"), (0, "defaulters")):
        rows_of = table[table[:, 0] == label] if len(table) else table
        cells = [
            " / ".join(f"{v:.1f}" for v in np.percentile(rows_of[:, c], QUANTILES))
            if len(rows_of)
            else "-"
            for c in (1, 2, 3)
        ]
        print(f"| {name} | {len(rows_of)} | " + " | ".join(cells) + " |")


if __name__ == "__main__":
    main()
