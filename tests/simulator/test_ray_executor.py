"""``experiment --executor ray``: the same records as the local executor, on a local cluster or
on one it joins. Ray is in the [dev] extra: without it these tests fail, they are not skipped."""

from __future__ import annotations

import contextlib
import os
import signal
import socket
import subprocess
import sys
import tempfile
import time
from collections.abc import Iterator
from pathlib import Path

import pytest
import ray

from simulator import experiment

TIMING = {"wall_s"}  # the only field of a record that may differ between two runs of a seed


@pytest.fixture(scope="module")
def grid(tmp_path_factory) -> list[str]:
    """A tiny grid's flags; every run of it reads one baseline from one cache."""
    cache = tmp_path_factory.mktemp("baselines")
    return [
        *("--datasets", "xor", "--policies", "plot,greedy", "--seeds", "2"),
        *("--steps", "30", "--batch", "8", "--param", "steps=10"),
        *("--baseline-steps", "300", "--baseline-cache", str(cache)),
    ]


@pytest.fixture
def ray_tmpdir(monkeypatch) -> Iterator[str]:
    """Ray's files in a short folder of this test's own (its socket paths have a length limit),
    not in a /tmp/ray others may share."""
    with tempfile.TemporaryDirectory(prefix="ray") as folder:
        monkeypatch.setenv("RAY_TMPDIR", folder)
        yield folder


def by_run(records: list[dict]) -> dict[tuple, dict]:
    """Records by (data set, policy, seed), without their timings: executors finish runs in no
    set order."""
    keyed = {
        (r["dataset"], r["policy"], r["seed"]): {k: v for k, v in r.items() if k not in TIMING}
        for r in records
    }
    assert len(keyed) == len(records)
    return keyed


@pytest.fixture(scope="module")
def local(grid, tmp_path_factory) -> list[dict]:
    """The grid's records from the local executor, in this process (--workers 1: the pool's
    workers run the same function, set up alike, and cost a torch import each)."""
    out = tmp_path_factory.mktemp("local")
    return experiment.main([*grid, "--workers", "1", "--out", str(out)])


def test_ray_executor_gives_the_local_executors_records(grid, local, tmp_path, ray_tmpdir):
    remote = experiment.main([*grid, "--executor", "ray", "--workers", "2", "--out", str(tmp_path)])
    assert len(local) == len(remote) == 4
    assert by_run(local) == by_run(remote)  # every regret, reward and curve, bit for bit
    assert all(len(r["regret_curve"]) == 30 for r in remote)
    assert not ray.is_initialized()  # the local cluster it started is shut down
    assert len((tmp_path / "results.jsonl").read_text().splitlines()) == 4
    assert "In-process experiment" in (tmp_path / "summary.md").read_text()


def free_port() -> int:
    with socket.socket() as probe:
        probe.bind(("127.0.0.1", 0))
        return int(probe.getsockname()[1])


@contextlib.contextmanager
def ray_head(num_cpus: int, log: Path) -> Iterator[str]:
    """A one-node cluster started as `ray start --head --block` (this venv's CLI), its output in
    ``log``; its address. Stopped by stopping that process, which stops the node's processes
    (not `ray stop`, which stops every Ray node on the machine); what of its process group is
    left after 30 s is killed."""
    port = free_port()
    with log.open("w") as sink:
        head = subprocess.Popen(
            [
                *(str(Path(sys.executable).with_name("ray")), "start", "--head", "--block"),
                *(f"--port={port}", f"--num-cpus={num_cpus}", "--node-ip-address=127.0.0.1"),
                "--include-dashboard=false",
            ],
            stdout=sink,
            stderr=subprocess.STDOUT,
            start_new_session=True,
        )
    try:
        deadline = time.monotonic() + 120
        while "block forever" not in log.read_text():  # what it prints once the node is up
            if head.poll() is not None or time.monotonic() > deadline:
                raise RuntimeError(f"ray start did not come up:\n{log.read_text()}")
            time.sleep(0.2)
        yield f"127.0.0.1:{port}"
    finally:
        head.terminate()
        try:
            head.wait(timeout=30)
        except subprocess.TimeoutExpired:
            os.killpg(head.pid, signal.SIGKILL)
            head.wait()


def test_ray_address_joins_a_running_cluster_and_leaves_it_running(
    grid, local, tmp_path, ray_tmpdir
):
    with ray_head(num_cpus=1, log=tmp_path / "head.log") as address:
        joined = experiment.main(
            [
                *grid,
                "--executor",
                "ray",
                "--ray-address",
                address,
                "--out",
                str(tmp_path / "joined"),
            ]
        )
        assert not ray.is_initialized()  # this driver disconnected
        ray.init(address=address)  # and the cluster still runs, with the CPU it was given
        try:
            assert ray.cluster_resources()["CPU"] == 1
        finally:
            ray.shutdown()
    assert by_run(joined) == by_run(local)


def test_executor_flags_are_checked_before_any_work(tmp_path):
    with pytest.raises(ValueError, match="--executor must be one of"):
        experiment.main(["--executor", "dask", "--out", str(tmp_path)])
    with pytest.raises(ValueError, match="--ray-address goes with --executor ray"):
        experiment.main(["--ray-address", "127.0.0.1:6379", "--out", str(tmp_path)])


def test_without_ray_the_error_names_the_extra(monkeypatch):
    from simulator.executors import import_ray

    monkeypatch.setitem(sys.modules, "ray", None)  # what an install without the extra sees
    with pytest.raises(ImportError, match=r"plot-lending\[ray\]"):
        import_ray()
