"""Screen policy variants fast: cumulative reward and pseudo-label acceptance, no regret baseline.

    python bench/plot_screen.py --datasets adult,bank,mnist --seeds 100,101 --steps 2000 \
        --policies greedy,plot,plot:margin=None --out runs/screen.jsonl
    python bench/plot_screen.py --table runs/screen.jsonl

The PLOT study of docs/RESULTS.md chose PLOT's defaults with this on seeds 100-101, which no
reported table uses. A run here is the experiment runner's own run
(``simulator.runs.run_in_process``) without the full-data baseline, whose regret the screen
does not need, so its reward equals that of ``python -m simulator experiment --first-seed 100``
for the same cell.
"""

from __future__ import annotations

import argparse
import json
import multiprocessing
from collections import defaultdict
from pathlib import Path
from typing import Any

import numpy as np
import torch
from tqdm import tqdm

Job = tuple[str, str, int, int, str]  # data set, policy spec, seed, T, start


def run(job: Job) -> dict[str, Any]:
    """One cell: the experiment runner's run (``simulator.runs.run_in_process``) with a baseline
    that accepts no one, since the screen does not read regret. One torch thread, as there."""
    from simulator.baseline import Baseline
    from simulator.datasets import load_dataset
    from simulator.runs import Args, Run, run_in_process
    from simulator.specs import parse_policy

    torch.set_num_threads(1)
    dataset_name, spec, seed, steps, start = job
    algorithm, params = parse_policy(spec, {})
    no_baseline = Baseline(np.zeros(len(load_dataset(dataset_name).y), bool), 0.0)
    args = Args(datasets=dataset_name, steps=steps, batch=32, start=start)
    record = run_in_process((args, Run(dataset_name, no_baseline, spec, algorithm, params, seed)))
    keep = (
        "reward",
        "accept_rate",
        "pseudo_labelled_pos",
        "pseudo_labelled_neg",
        "pseudo_accept_rate_pos",
        "pseudo_accept_rate_neg",
        "accept_rate_incumbent_rejects",
        "wall_s",
    )
    return {"dataset": dataset_name, "policy": spec, "seed": seed, "steps": steps,
            "start": start, **{k: record.get(k) for k in keep}}  # fmt: skip


def table(records: list[dict[str, Any]]) -> str:
    """Markdown: mean ± std of reward over seeds, and the pooled pseudo-label acceptance."""
    cells: dict[tuple[str, str, str], list[dict[str, Any]]] = defaultdict(list)
    for record in records:
        cells[(record["dataset"], record.get("start", "cold"), record["policy"])].append(record)
    lines = [
        "| data set | start | policy | seeds | reward | accept rate | P(acc \\| pseudo, y=1) "
        "| P(acc \\| pseudo, y=0) | ratio |",
        "|---|---|---|---|---|---|---|---|---|",
    ]
    for (dataset, start, policy), runs in sorted(cells.items()):
        reward = np.array([r["reward"] for r in runs])
        accepted = np.zeros(2)
        seen = np.zeros(2)
        for r in runs:
            for i, label in enumerate(("pos", "neg")):
                n = r[f"pseudo_labelled_{label}"] or 0
                seen[i] += n
                accepted[i] += n * (r[f"pseudo_accept_rate_{label}"] or 0)
        rates = np.divide(accepted, seen, out=np.full(2, np.nan), where=seen > 0)
        ratio = rates[0] / rates[1] if seen.all() and rates[1] > 0 else np.nan
        fmt = [("-" if np.isnan(v) else f"{v:.2f}") for v in (*rates, ratio)]
        lines.append(
            f"| {dataset} | {start} | {policy} | {len(runs)} | {reward.mean():.0f} ± "
            f"{reward.std():.0f} | {np.mean([r['accept_rate'] for r in runs]):.3f} | "
            + " | ".join(fmt)
            + " |"
        )
    return "\n".join(lines)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--datasets", default="adult,bank,mnist")
    parser.add_argument("--policies", default="greedy,plot")
    parser.add_argument("--seeds", default="100,101", help="comma-separated seeds")
    parser.add_argument("--steps", type=int, default=2000)
    parser.add_argument("--start", default="cold", choices=["cold", "incumbent"])
    parser.add_argument("--workers", type=int, default=2)
    parser.add_argument("--out", default="runs/screen.jsonl")
    parser.add_argument("--table", help="only print the table of these comma-separated JSONL")
    args = parser.parse_args()
    if args.table:
        records = [
            json.loads(line)
            for path in args.table.split(",")
            for line in Path(path).read_text().splitlines()
            if line.strip()
        ]
        print(table(records))
        return
    jobs: list[Job] = [
        (dataset, spec, int(seed), args.steps, args.start)
        for dataset in args.datasets.split(",")
        for spec in args.policies.split(",")
        for seed in args.seeds.split(",")
    ]
    out = Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    records = []
    with multiprocessing.get_context("spawn").Pool(args.workers) as pool, out.open("w") as sink:
        for record in tqdm(pool.imap_unordered(run, jobs), total=len(jobs), desc="runs"):
            records.append(record)
            sink.write(json.dumps(record) + "\n")
            sink.flush()
    print(table(records))


if __name__ == "__main__":
    main()
