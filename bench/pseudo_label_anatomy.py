"""Which pseudo-labelled applicants does PLOT's clone lend to? A table by base logit and label.

    python bench/pseudo_label_anatomy.py --dataset adult --steps 300 --seed 100

Runs PLOT in process (cold start, i.i.d. batches, outcomes at once) and, for every pseudo-labelled
applicant, records its base-model logit, its true label and whether the clone accepted it. It
prints, per base-logit bucket and label, how many were pseudo-labelled and the share accepted;
once for the authors' settings (``plot_paper``) and once for the default ``plot``. It is the
measurement behind the study in docs/RESULTS.md: why the authors' clone lends to pseudo-labelled
defaulters nearly as often as to repayers, and what the default does instead.
"""

from __future__ import annotations

import argparse
import itertools

import numpy as np
import torch
from tqdm import tqdm

from service.policies import make_policy
from simulator.datasets import load_dataset
from simulator.specs import parse_policy

BUCKETS = [-np.inf, -20, -10, -5, -2, -1, 0]


def anatomy(spec: str, dataset_name: str, steps: int, seed: int) -> list[str]:
    """The table's rows for one policy spec (``algorithm[:name=value...]``)."""
    dataset = load_dataset(dataset_name)
    algorithm, params = parse_policy(spec, {})
    policy = make_policy(algorithm, dataset.n_features, **{"seed": seed, **params})
    rng = np.random.default_rng(seed)
    logits, labels, accepted = [], [], []
    for _ in tqdm(range(steps), desc=spec, leave=False):
        rows = rng.integers(0, len(dataset.y), size=32)
        X = dataset.X[rows]
        decisions = policy.decide(X)
        pseudo = decisions.pseudo_labelled
        if pseudo.any():
            base = np.log(decisions.p_base[pseudo]) - np.log1p(-decisions.p_base[pseudo])
            logits.append(base)
            labels.append(dataset.y[rows][pseudo])
            accepted.append(decisions.accept[pseudo])
        policy.learn(X[decisions.accept], dataset.y[rows][decisions.accept])
    f, y, a = (np.concatenate(v) if v else np.empty(0) for v in (logits, labels, accepted))
    lines = []
    for low, high in itertools.pairwise(BUCKETS):
        cells = []
        for label in (1, 0):
            inside = (f >= low) & (f < high) & (y == label)
            rate = f"{a[inside].mean():.2f}" if inside.any() else "-"
            cells.append(f"{int(inside.sum())} | {rate}")
        lines.append(f"| {spec} | [{low:g}, {high:g}) | {' | '.join(cells)} |")
    rates = [a[y == label].mean() if (y == label).any() else float("nan") for label in (1, 0)]
    lines.append(
        f"| {spec} | all | {int((y == 1).sum())} | {rates[0]:.2f} | "
        f"{int((y == 0).sum())} | {rates[1]:.2f} |"
    )
    return lines


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--dataset", default="adult")
    parser.add_argument("--steps", type=int, default=300)
    parser.add_argument("--seed", type=int, default=100)
    parser.add_argument("--policies", default="plot_paper,plot")
    args = parser.parse_args()
    torch.set_num_threads(1)
    print(f"{args.dataset}, T = {args.steps}, seed {args.seed}: pseudo-labelled applicants")
    print("| policy | base logit | repayers | accepted | defaulters | accepted |")
    print("|---|---|---|---|---|---|")
    for spec in args.policies.split(","):
        print("\n".join(anatomy(spec, args.dataset, args.steps, args.seed)), flush=True)


if __name__ == "__main__":
    main()
