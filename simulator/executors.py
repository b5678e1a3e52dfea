"""Where a grid's runs execute: processes on this machine, or Ray tasks on a cluster.

Both executors take the grid's jobs and yield one record per run as it finishes (in no set
order), so :func:`simulator.runs.collect` writes and counts them alike. Both call the same
:func:`simulator.runs.run_in_process` with torch single-threaded, so a seed gives the same
record whichever ran it. Ray is the optional ``[ray]`` extra, imported only by :func:`run_ray`.
"""

from __future__ import annotations

import multiprocessing
import os
from collections.abc import Iterator, Sequence
from types import ModuleType
from typing import Any

import torch

from simulator.runs import Args, Run, run_in_process

Job = tuple[Args, Run]
EXECUTORS = ("local", "ray")


def single_threaded() -> None:
    """A worker's setup: torch on one thread (tiny matrices: threads cost more than they give;
    and every executor must compute alike)."""
    torch.set_num_threads(1)


def run_single_threaded(job: Job) -> dict[str, Any]:
    """:func:`run_in_process` in a worker that may not have run :func:`single_threaded` (a Ray
    worker process serves many tasks, of any job)."""
    single_threaded()
    return run_in_process(job)


def run_local(jobs: Sequence[Job], workers: int = 0) -> Iterator[dict[str, Any]]:
    """The runs on this machine: ``workers`` spawned processes (0: one per core), or in this
    process when that is one."""
    workers = min(workers or os.cpu_count() or 1, len(jobs))
    if workers <= 1:
        single_threaded()
        yield from map(run_in_process, jobs)
        return
    with multiprocessing.get_context("spawn").Pool(workers, single_threaded) as pool:
        yield from pool.imap_unordered(run_in_process, jobs)


def import_ray() -> ModuleType:
    """The ray module, or an error that says which extra installs it."""
    try:
        import ray
    except ImportError as error:
        raise ImportError(
            "--executor ray needs Ray: pip install 'plot-lending[ray]' (or the [dev] extra)"
        ) from error
    return ray


def run_ray(
    jobs: Sequence[Job], address: str | None = None, workers: int = 0
) -> Iterator[dict[str, Any]]:
    """The runs as Ray tasks of one CPU each, yielded as they finish.

    ``address`` None starts a local cluster (``workers`` CPUs, 0: all of this machine's) and
    shuts it down at the end, also on error; an address (``HOST:PORT``, or ``auto``) joins that
    cluster, which keeps running afterwards: this driver only disconnects. Every node needs this
    package installed and the data sets under its ``PLOT_DATA_DIR``.
    """
    ray = import_ray()
    if address is None:
        ray.init(num_cpus=workers or None)
    else:
        ray.init(address=address)
    try:
        task = ray.remote(num_cpus=1)(run_single_threaded)
        pending = [task.remote(job) for job in jobs]
        while pending:
            done, pending = ray.wait(pending, num_returns=1)
            yield from ray.get(done)
    finally:
        # A local cluster stops with its driver; a joined one only loses this driver (and the
        # job's tasks still pending).
        ray.shutdown()
