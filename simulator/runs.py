"""The runs library: a grid of data sets x policies x seeds, and one run of it in process.

What the commands share (:mod:`simulator.experiment` runs the grid in process,
:mod:`simulator.replay` over HTTP): the grid's settings (:class:`Args`, whose fields are both
commands' flags), the plan, the data sets and baselines, seeding, the record of a run and the
results file.
"""

from __future__ import annotations

import functools
import json
import random
import shlex
import sys
from collections.abc import Iterable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import torch
from tqdm import tqdm

from service.policies import make_policy
from simulator.baseline import Baseline, cached_baseline
from simulator.clients import LocalClient
from simulator.datasets import Dataset, load_dataset
from simulator.protocol import STARTS, Episode, run_episode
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
    """number of seeds; runs use seeds first_seed..first_seed+seeds-1 (policy, batches, delays)"""
    first_seed: int = 0
    """the first seed (e.g. 100: choose defaults on seeds that are not reported, 0..4)"""
    steps: int = 2000
    """T, the number of batches"""
    batch: int = 32
    """B, applicants per batch"""
    delay: str = "0"
    """outcome delay: 0, fixed:K or geometric:MEAN (in batches)"""
    order: str = "iid"
    """iid (with replacement, the paper's protocol) or file (each row once, in file order)"""
    start: str = "cold"
    """cold (no data: the first batch is accepted whole) or incumbent (the policy starts from
    the outcomes of the loans an incumbent scorecard granted among --history applicants;
    simulator/incumbent.py)"""
    history: int = 2000
    """N, history applicants the incumbent decides before batch 1 (--start incumbent)"""
    incumbent_accept: float = 0.3
    """F, the share of the history applicants the incumbent lends to (its top F by score)"""
    incumbent_segment: bool = False
    """the incumbent served one segment only (x_j <= median for a column j drawn by the seed):
    the history holds no outcome from outside it (simulator/incumbent.py)"""
    label: str | None = None
    """csv data sets: the label column"""
    positive: str | None = None
    """csv data sets: the label value that means repaid / positive"""
    drop: str = ""
    """csv data sets: comma-separated columns to leave out"""
    max_exploratory: int | None = None
    """exploration budget: at most this many optimism-driven accepts per batch (None: no cap)"""
    baseline_steps: int = 20_000
    """Adam steps of the full-data regret baseline"""
    baseline_cache: str = ""
    """folder of the fitted baselines' cache ('' : $PLOT_CACHE_DIR, else ~/.cache/plot-lending;
    'off': refit every time)"""
    workers: int = 0
    """parallel processes (0: one per core)"""
    out: str = "runs/experiment"
    """output folder"""


@dataclass(frozen=True)
class Run:
    """One cell of the grid: a policy on a data set with one seed."""

    dataset: str
    baseline: Baseline
    label: str
    algorithm: str
    params: dict[str, Any]
    seed: int


def load(args: Args, name: str) -> Dataset:
    """A data set by name; the csv options go with ``csv:PATH`` only. Cached per process."""
    if not name.startswith("csv:"):
        return _load(name)
    return _load(name, args.label, args.positive, tuple(c for c in args.drop.split(",") if c))


@functools.lru_cache(maxsize=4)
def _load(
    name: str, label: str | None = None, positive: str | None = None, drop: tuple[str, ...] = ()
) -> Dataset:
    if name.startswith("csv:"):
        return load_dataset(name, label=label, positive=positive, drop=drop)
    return load_dataset(name)


def episode_of(args: Args, seed: int) -> Episode:
    """The protocol's knobs of one run."""
    return Episode(
        args.steps,
        args.batch,
        seed,
        args.delay,
        args.order,
        args.start,
        args.history,
        args.incumbent_accept,
        args.incumbent_segment,
    )


def plan(args: Args) -> list[Run]:
    """Every run of the grid, with each data set's full-data baseline fitted once (or read
    from the cache)."""
    if args.start not in STARTS:
        raise ValueError(f"--start must be one of {STARTS}, got {args.start!r}")
    if args.incumbent_segment and args.start != "incumbent":
        raise ValueError("--incumbent-segment builds the history of --start incumbent only")
    global_params = parse_assignments(args.params)
    policies = [(spec, *parse_policy(spec, global_params)) for spec in args.policies.split(",")]
    check_global_params(global_params, [algorithm for _, algorithm, _ in policies])
    runs = []
    for name in [n for n in args.datasets.split(",") if n]:
        dataset = load(args, name)
        baseline = cached_baseline(dataset, args.baseline_steps, args.baseline_cache)
        tqdm.write(
            f"{name}: n={len(dataset.y)} d={dataset.n_features} "
            f"full-data baseline accuracy {baseline.accuracy:.4f}"
        )
        runs += [
            Run(name, baseline, label, algorithm, params, seed)
            for label, algorithm, params in policies
            for seed in range(args.first_seed, args.first_seed + args.seeds)
        ]
    return runs


def seed_everything(seed: int) -> None:
    """Seed every global generator a run could touch (policies also own private ones)."""
    random.seed(seed)
    np.random.seed(seed)
    torch.manual_seed(seed)


def run_in_process(job: tuple[Args, Run]) -> dict[str, Any]:
    """One run, in a worker process."""
    args, run = job
    seed_everything(run.seed)
    dataset = load(args, run.dataset)
    policy = make_policy(run.algorithm, dataset.n_features, **{"seed": run.seed, **run.params})
    episode = episode_of(args, run.seed)
    client = LocalClient(policy, max_exploratory=args.max_exploratory)
    return run_record(run, "in-process", run_episode(client, dataset, run.baseline, episode))


def run_record(run: Run, client: str, episode: dict[str, Any], **extra: Any) -> dict[str, Any]:
    """A line of results.jsonl: which run it was (policy label, algorithm, parameters, client
    and ``extra``, e.g. the server-side policy's name), then the episode's record.

    Examples
    --------
    >>> run = Run("synthetic", None, "plot", "plot", {}, 0)
    >>> list(run_record(run, "http", {"regret": 1.0}, server_policy="p"))
    ['policy', 'algorithm', 'params', 'client', 'server_policy', 'regret']
    """
    return {
        "policy": run.label,
        "algorithm": run.algorithm,
        "params": run.params,
        "client": client,
        **extra,
        **episode,
    }


def collect(records: Iterable[dict[str, Any]], total: int, out: Path) -> list[dict[str, Any]]:
    """Write each record to ``out/results.jsonl`` as it comes, with a progress bar; returns
    them."""
    collected = []
    with (out / "results.jsonl").open("w") as sink:
        for record in tqdm(records, total=total, desc="runs"):
            collected.append(record)
            sink.write(json.dumps(record) + "\n")
            sink.flush()
    return collected


def command_line(subcommand: str, argv: list[str] | None) -> str:
    """The command a report says it was made by: ``argv`` when given, else this process's."""
    words = sys.argv[1:] if argv is None else [subcommand, *argv]
    return "python -m simulator " + " ".join(shlex.quote(w) for w in words)
