"""Round 8: one run traced batch by batch, to see how PLOT stalls on Bank.

    PLOT_DATA_DIR=../shared/datasets python docs/results/study/round8_trace.py \
        --dataset bank --seed 134 --policies plot,greedy:optimizer=adamw:weight_decay=0.1

The experiment runner's in-process episode (``simulator.protocol.run_episode``, cold start,
T = 2000, B = 32, as ``bench/plot_screen.py``, so the same rewards as its records) with the
policy's ``_decide`` wrapped. Per window of batches it prints the cumulative reward at the
window's end, the loans granted, and, for PLOT with a screen, the pseudo-labelled applicants,
the *candidates* (base rejects within the margin on the screen, before the coin) and the base
rejects that the screen would lend to (``f_screen >= 0``), which the pseudo set leaves out.
"""

from __future__ import annotations

import argparse
from typing import Any

import numpy as np
import torch

from service.policies import make_policy
from simulator.baseline import Baseline
from simulator.clients import LocalClient
from simulator.protocol import run_episode
from simulator.runs import Args, episode_of, load, seed_everything
from simulator.specs import parse_policy


def trace(
    dataset_name: str, spec: str, seed: int, steps: int, order: str = "iid"
) -> list[dict[str, Any]]:
    """Per batch: loans, pseudo points, candidates, screen-accepted base rejects, reward."""
    algorithm, params = parse_policy(spec, {})
    args = Args(datasets=dataset_name, steps=steps, batch=32, order=order)
    seed_everything(seed)
    dataset = load(args, dataset_name)
    policy = make_policy(algorithm, dataset.n_features, **{"seed": seed, **params})
    rows: list[dict[str, Any]] = []
    decide = policy.decide

    def traced(X: Any) -> Any:
        decisions = decide(X)
        row = {"loans": int(decisions.accept.sum()), "pseudo": int(decisions.pseudo_labelled.sum())}
        screen = getattr(policy, "_screen", None)
        if screen is not None and policy.model_version > 0:
            features = policy._as_features(X)
            base, on_screen = policy._model.logits(features), screen.logits(features)
            rejects = base < 0
            candidates = policy._pseudo_candidates(features, base, on_screen)  # type: ignore[attr-defined]
            row["candidates"] = int(candidates.sum())
            row["screen_lends"] = int((rejects & (on_screen >= 0)).sum())
        rows.append(row)
        return decisions

    policy.decide = traced  # type: ignore[method-assign]
    no_baseline = Baseline(np.zeros(len(dataset.y), bool), 0.0)
    record = run_episode(LocalClient(policy), dataset, no_baseline, episode_of(args, seed))
    for row, reward in zip(rows, record["reward_curve"], strict=True):
        row["reward"] = reward
    return rows


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--dataset", default="bank")
    parser.add_argument("--seed", type=int, default=134)
    parser.add_argument("--steps", type=int, default=2000)
    parser.add_argument("--policies", default="plot,greedy:optimizer=adamw:weight_decay=0.1")
    parser.add_argument("--window", type=int, default=200, help="batches per printed row")
    parser.add_argument("--order", default="iid", choices=["iid", "file"])
    args = parser.parse_args()
    torch.set_num_threads(1)
    for spec in args.policies.split(","):
        rows = trace(args.dataset, spec, args.seed, args.steps, args.order)
        print(f"\n{spec}, {args.dataset}, seed {args.seed}: final reward {rows[-1]['reward']:.0f}")
        print("| batches | reward at the end | loans | pseudo-labelled | candidates "
              "| base rejects the screen lends to |")  # fmt: skip
        print("|---|---|---|---|---|---|")
        for start in range(0, len(rows), args.window):
            window = rows[start : start + args.window]
            total = {k: sum(r.get(k, 0) for r in window) for k in window[-1]}
            cells = [f"{total[k]}" if k in window[-1] else "-" for k in
                     ("loans", "pseudo", "candidates", "screen_lends")]  # fmt: skip
            end = start + len(window)
            print(f"| {start + 1}-{end} | {window[-1]['reward']:.0f} | " + " | ".join(cells) + " |")


if __name__ == "__main__":
    main()
