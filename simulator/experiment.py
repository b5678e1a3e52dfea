"""Run the paper's protocol in process for a grid of data sets x policies x seeds.

    python -m simulator experiment --datasets adult,bank --policies plot,greedy --seeds 5 \
        --steps 2000 --batch 32 --out runs/grid

writes ``results.jsonl`` (one record per run), ``summary.md`` and PNG plots into ``--out``.
Runs are spread over the cores, one process each, torch single-threaded in each.
"""

from __future__ import annotations

import multiprocessing
import os
from pathlib import Path
from typing import Any

import torch

from simulator.cli_args import parse_args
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


def _init_worker() -> None:
    torch.set_num_threads(1)  # tiny matrices: threads cost more than they give


def main(argv: list[str] | None = None) -> list[dict[str, Any]]:
    args = parse_args(Args, argv, prog="python -m simulator experiment")
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    runs = plan(args)
    jobs = [(args, run) for run in runs]
    workers = min(args.workers or os.cpu_count() or 1, len(jobs))
    if workers <= 1:
        _init_worker()
        records = collect(map(run_in_process, jobs), len(jobs), out)
    else:
        with multiprocessing.get_context("spawn").Pool(workers, _init_worker) as pool:
            records = collect(pool.imap_unordered(run_in_process, jobs), len(jobs), out)

    write_report(records, out, "In-process experiment", command_line("experiment", argv))
    if "xor" in args.datasets.split(","):
        from simulator.xor_figure import draw_xor_boundaries

        draw_xor_boundaries(out / "xor_boundary.png")
    print((out / "summary.md").read_text())
    return records
