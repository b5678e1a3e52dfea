"""Run the paper's protocol in process for a grid of data sets x policies x seeds.

    python -m simulator experiment --datasets adult,bank --policies plot,greedy --seeds 5 \
        --steps 2000 --batch 32 --out runs/grid

writes ``results.jsonl`` (one record per run), ``summary.md`` and PNG plots into ``--out``.
Runs are spread over the cores, one process each, torch single-threaded in each.
"""

from __future__ import annotations

import functools
import json
import multiprocessing
import os
import random
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import torch
from tqdm import tqdm

from service.policies import make_policy
from simulator.baseline import Baseline, fit_baseline
from simulator.cli_args import parse_args
from simulator.clients import LocalClient
from simulator.datasets import Dataset, load_dataset
from simulator.protocol import Episode, run_episode
from simulator.report import write_report
from simulator.specs import check_global_params, parse_assignments, parse_policy


@dataclass
class Args:
    """Run the bank-loan protocol for data sets x policies x seeds, in process."""

    datasets: str = "synthetic"
    """comma-separated data sets: adult, bank, mnist, xor, synthetic, or csv:PATH"""
    policies: str = "plot,greedy"
    """comma-separated policies, each algorithm[:name=value...], e.g. plot:decide_with=selected"""
    params: list[str] = field(default_factory=list)
    """name=value for every policy that takes that hyper-parameter (repeatable)"""
    seeds: int = 5
    """number of seeds; runs use seeds 0..seeds-1 (policy, batches and delays)"""
    steps: int = 2000
    """T, the number of batches"""
    batch: int = 32
    """B, applicants per batch"""
    delay: str = "0"
    """outcome delay: 0, fixed:K or geometric:MEAN (in batches)"""
    order: str = "iid"
    """iid (with replacement, the paper's protocol) or file (each row once, in file order)"""
    label: str | None = None
    """csv data sets: the label column"""
    positive: str | None = None
    """csv data sets: the label value that means repaid / positive"""
    drop: str = ""
    """csv data sets: comma-separated columns to leave out"""
    baseline_steps: int = 20_000
    """Adam steps of the full-data regret baseline"""
    workers: int = 0
    """parallel processes (0: one per core)"""
    out: str = "runs/experiment"
    """output folder"""


def load(args: Args, name: str) -> Dataset:
    """A data set by name; the csv options go with ``csv:PATH`` only."""
    if not name.startswith("csv:"):
        return load_dataset(name)
    drop = tuple(c for c in args.drop.split(",") if c)
    return _load_csv(name, args.label, args.positive, drop)


@functools.lru_cache(maxsize=4)
def _load_csv(name: str, label: str | None, positive: str | None, drop: tuple[str, ...]) -> Dataset:
    return load_dataset(name, label=label, positive=positive, drop=drop)


_cached_dataset = functools.lru_cache(maxsize=4)(load_dataset)


def run_one(task: tuple[Args, str, Baseline, str, str, dict[str, Any], int]) -> dict[str, Any]:
    """One (data set, policy, seed) run; executed in a worker process."""
    args, dataset_name, baseline, label, algorithm, params, seed = task
    # seeding: every generator the run could touch (the policies own private ones besides)
    random.seed(seed)
    np.random.seed(seed)
    torch.manual_seed(seed)

    dataset = load(args, dataset_name) if dataset_name.startswith("csv:") else _cached_dataset(
        dataset_name
    )
    policy = make_policy(algorithm, dataset.n_features, **{"seed": seed, **params})
    episode = Episode(args.steps, args.batch, seed, args.delay, args.order)
    record = run_episode(LocalClient(policy), dataset, baseline, episode)
    return {"policy": label, "algorithm": algorithm, "params": params, **record}


def _init_worker() -> None:
    torch.set_num_threads(1)  # tiny matrices: threads cost more than they give


def main(argv: list[str] | None = None) -> list[dict[str, Any]]:
    args = parse_args(Args, argv, prog="python -m simulator experiment")
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    global_params = parse_assignments(args.params)
    policies = [(spec, *parse_policy(spec, global_params)) for spec in args.policies.split(",")]
    check_global_params(global_params, [algorithm for _, algorithm, _ in policies])
    dataset_names = [name for name in args.datasets.split(",") if name]

    tasks = []
    for name in tqdm(dataset_names, desc="baselines", leave=False):
        dataset = load(args, name)
        baseline = fit_baseline(dataset, steps=args.baseline_steps)
        tqdm.write(f"{name}: n={len(dataset.y)} d={dataset.n_features} "
                   f"baseline accuracy {baseline.accuracy:.4f}")  # fmt: skip
        for label, algorithm, params in policies:
            tasks += [(args, name, baseline, label, algorithm, params, s) for s in range(args.seeds)]

    workers = args.workers or os.cpu_count() or 1
    records: list[dict[str, Any]] = []
    with (out / "results.jsonl").open("w") as sink:
        if workers == 1:
            _init_worker()
            stream = map(run_one, tasks)
        else:
            pool = multiprocessing.get_context("spawn").Pool(workers, initializer=_init_worker)
            stream = pool.imap_unordered(run_one, tasks)
        for record in tqdm(stream, total=len(tasks), desc="runs"):
            records.append(record)
            sink.write(json.dumps(record) + "\n")
            sink.flush()
        if workers != 1:
            pool.close()
            pool.join()

    write_report(records, out, title="In-process experiment", command=_command(argv))
    if "xor" in dataset_names:
        from simulator.xor_figure import draw_xor_boundaries

        draw_xor_boundaries(out / "xor_boundary.png")
    print((out / "summary.md").read_text())
    return records


def _command(argv: list[str] | None) -> str:
    import shlex
    import sys

    words = sys.argv[1:] if argv is None else ["experiment", *argv]
    return "python -m simulator " + " ".join(shlex.quote(w) for w in words)
