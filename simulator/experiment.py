"""Run the paper's protocol in process for a grid of data sets x policies x seeds.

    python -m simulator experiment --datasets adult,bank --policies plot,greedy --seeds 5 \
        --steps 2000 --batch 32 --out runs/grid

writes ``results.jsonl`` (one record per run), ``summary.md`` and PNG plots into ``--out``.
Runs are spread over the cores, one process each, torch single-threaded in each; with
``--executor ray`` they are Ray tasks instead, on a local cluster or the one at ``--ray-address``
(simulator/executors.py), with the same records for the same seeds.
"""

from __future__ import annotations

from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from simulator.cli_args import parse_args
from simulator.executors import EXECUTORS, Job, run_local, run_ray
from simulator.report import write_report
from simulator.runs import (  # re-exported: the runs library's names, as they were here
    Args,
    Run,
    collect,
    command_line,
    episode_of,
    load,
    plan,
    run_in_process,
    run_record,
    seed_everything,
)

__all__ = [
    "Args",
    "ExperimentArgs",
    "Run",
    "collect",
    "command_line",
    "episode_of",
    "load",
    "main",
    "plan",
    "run_in_process",
    "run_record",
    "seed_everything",
]


@dataclass
class ExperimentArgs(Args):
    """Run the bank-loan protocol for data sets x policies x seeds, in process."""

    executor: str = "local"
    """where the runs execute: local (--workers processes on this machine) or ray (Ray tasks of
    one CPU each; the [ray] extra)"""
    ray_address: str | None = None
    """--executor ray: the cluster to join (HOST:PORT, or auto); None starts a local one of
    --workers CPUs (0: all) and stops it at the end"""


def check_executor(args: ExperimentArgs) -> None:
    """Refuse an unknown executor, or --ray-address without --executor ray, before any baseline
    is fitted."""
    if args.executor not in EXECUTORS:
        raise ValueError(f"--executor must be one of {EXECUTORS}, got {args.executor!r}")
    if args.ray_address is not None and args.executor != "ray":
        raise ValueError("--ray-address goes with --executor ray")


def execute(args: ExperimentArgs, jobs: list[Job]) -> Iterator[dict[str, Any]]:
    """The runs' records as they finish, from the executor ``args`` names."""
    if args.executor == "ray":
        return run_ray(jobs, args.ray_address, args.workers)
    return run_local(jobs, args.workers)


def main(argv: list[str] | None = None) -> list[dict[str, Any]]:
    args = parse_args(ExperimentArgs, argv, prog="python -m simulator experiment")
    check_executor(args)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    runs = plan(args)
    jobs: list[Job] = [(args, run) for run in runs]
    records = collect(execute(args, jobs), len(jobs), out)

    write_report(records, out, "In-process experiment", command_line("experiment", argv))
    if "xor" in args.datasets.split(","):
        from simulator.xor_figure import draw_xor_boundaries

        draw_xor_boundaries(out / "xor_boundary.png")
    print((out / "summary.md").read_text())
    return records
