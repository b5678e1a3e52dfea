"""Decide throughput of several server processes on one database (docs/BENCHMARKS.md).

    make bench-processes
    # = python tests/pg_cluster.py -- python bench/bench_processes.py --db {url}

For 1, 2 and 4 processes: 4 PLOT policies (the default configuration, 20 features), 8 clients
that each send a decide of 32 applicants, then its accepted outcomes, for ``--seconds``, in
``--repeats`` rounds over the process counts in turn. ``--routing`` says where a request goes:
``random``, a random process for each request (a load balancer that knows nothing of policies;
the outcomes to ``/v1/feedback``), or ``policy``, every request of a policy to the same process
(one that routes by the path ``/v1/policies/{name}/...``, the outcomes to that policy's
``/feedback``: no process then has to catch up on another's decides). Printed: decides per
second (the median round, and the range over rounds), the speed-up over 1 process, HTTP p50/p99
of a decide, and the policy step alone (in process, the same policy and data size) for
comparison. Also on a SQLite file, where the processes share the same protocol (flock files)
but SQLite has one writer at a time.
"""

from __future__ import annotations

import argparse
import contextlib
import itertools
import os
import statistics
import tempfile
import threading
import time
from pathlib import Path

import httpx
import numpy as np

from service.policies import make_policy
from simulator.server import spawn_server

FEATURES, BATCH, POLICIES = 20, 32, 4


def truth(X: np.ndarray) -> np.ndarray:
    return X[:, :3].sum(axis=1) > 0


def policy_step_ms(batches: int = 40) -> float:
    """The default PLOT's decide alone (train + decide), median over a run of batches."""
    rng = np.random.default_rng(0)
    policy = make_policy("plot", FEATURES)
    times = []
    for _ in range(batches):
        X = rng.standard_normal((BATCH, FEATURES)).astype(np.float32)
        started = time.perf_counter()
        decisions = policy.decide(X)
        times.append(time.perf_counter() - started)
        policy.learn(X[decisions.accept], truth(X[decisions.accept]).astype(np.float32))
    return 1000 * statistics.median(times[batches // 2 :])


def measure(
    db: str,
    processes: int,
    seconds: float,
    log_dir: Path,
    round_tag: str = "",
    clients: int = 8,
    routing: str = "random",
) -> dict[str, float]:
    with contextlib.ExitStack() as stack:
        servers = [
            stack.enter_context(spawn_server(db, log_path=log_dir / f"s{i}.log"))
            for i in range(processes)
        ]
        urls = [server.url for server in servers]
        tag = f"{round_tag}n{processes}"  # fresh policies each round
        for p in range(POLICIES):
            body = {"name": f"{tag}-{p}", "algorithm": "plot", "features": FEATURES}
            assert httpx.post(f"{urls[0]}/v1/policies", json=body).is_success
        latencies: list[float] = []
        done = threading.Event()
        warm = threading.Event()
        lock = threading.Lock()

        def client(seed: int) -> None:
            rng = np.random.default_rng(seed)
            https = [httpx.Client(base_url=url, timeout=120) for url in urls]
            while not done.is_set():
                policy = int(rng.integers(POLICIES))
                name = f"{tag}-{policy}"
                X = rng.standard_normal((BATCH, FEATURES)).round(4)
                # by policy: the process the policy's path hashes to (here policy mod n)
                home = https[policy % len(urls)] if routing == "policy" else None
                started = time.perf_counter()
                response = (home or https[rng.integers(len(urls))]).post(
                    f"/v1/policies/{name}/decide", json={"applicants": X.tolist()}
                )
                elapsed = time.perf_counter() - started
                assert response.status_code == 200, response.text
                if warm.is_set():
                    with lock:
                        latencies.append(elapsed)
                decided = response.json()["decisions"]
                outcomes = [
                    {"decision_id": d["decision_id"], "repaid": bool(y)}
                    for d, y in zip(decided, truth(X), strict=True)
                    if d["accept"]
                ]
                if outcomes:
                    target = home or https[rng.integers(len(urls))]
                    path = f"/v1/policies/{name}/feedback" if home else "/v1/feedback"
                    answer = target.post(path, json={"outcomes": outcomes})
                    assert answer.status_code == 200, answer.text

        threads = [threading.Thread(target=client, args=(s,)) for s in range(clients)]
        for thread in threads:
            thread.start()
        time.sleep(min(10.0, seconds / 3))  # past the cold starts and first loads
        server_pids = [server.process.pid for server in servers]
        warm.set()
        before = cpu_snapshot(server_pids)
        time.sleep(seconds)
        with lock:
            count = len(latencies)
        after = cpu_snapshot(server_pids)
        done.set()
        for thread in threads:
            thread.join()
    ms = sorted(1000 * t for t in latencies)
    return {
        "per_s": count / seconds,
        "p50": ms[len(ms) // 2],
        "p99": ms[min(len(ms) - 1, int(0.99 * len(ms)))],
        # cores kept busy over the window, by whom
        **{key: (after[key] - before[key]) / seconds for key in before},
    }


_TICK = os.sysconf("SC_CLK_TCK")


def _process_cpu(stat: str, with_children: bool = False) -> float:
    """CPU seconds of a /proc/<pid>/stat line (utime + stime, and its reaped children's)."""
    fields = stat.rsplit(")", 1)[1].split()  # after the command name, which may hold spaces
    used = int(fields[11]) + int(fields[12])  # utime, stime
    if with_children:
        used += int(fields[13]) + int(fields[14])  # cutime, cstime
    return used / _TICK


def cpu_snapshot(server_pids: list[int]) -> dict[str, float]:
    """CPU seconds so far of the server processes, of PostgreSQL (every ``postgres`` process,
    with the backends that have exited, which the postmaster has reaped), of this process (the
    clients), and of the whole machine (busy = all but idle and iowait)."""
    servers = sum(_process_cpu(Path(f"/proc/{pid}/stat").read_text()) for pid in server_pids)
    database = 0.0
    for stat in Path("/proc").glob("[0-9]*/stat"):
        with contextlib.suppress(OSError):
            line = stat.read_text()
            if line.split(" (", 1)[1].startswith("postgres)"):
                database += _process_cpu(line, with_children=True)
    clients = _process_cpu(Path("/proc/self/stat").read_text())
    total = [int(v) for v in Path("/proc/stat").read_text().split("\n", 1)[0].split()[1:]]
    busy = (sum(total) - total[3] - total[4]) / _TICK  # all but idle and iowait
    return {"servers": servers, "database": database, "clients": clients, "machine": busy}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--db", required=True, help="a PostgreSQL URL (an empty database)")
    parser.add_argument("--processes", default="1,2,4")
    parser.add_argument("--seconds", type=float, default=30.0)
    parser.add_argument(
        "--repeats",
        type=int,
        default=3,
        help="rounds over the process counts, in turn (3); a row is the median round, since "
        "one round's figure moves by a third from run to run on a shared 2-core machine",
    )
    parser.add_argument(
        "--clients", type=int, default=8, help="client threads, each one request at a time (8)"
    )
    parser.add_argument(
        "--routing",
        default="random,policy",
        help="comma-separated: random (each request to a random process) and/or policy (each "
        "policy's requests to one process)",
    )
    parser.add_argument("--no-sqlite", action="store_true", help="skip the SQLite file rows")
    args = parser.parse_args()
    counts = [int(n) for n in args.processes.split(",")]
    step = policy_step_ms()
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        targets = [("PostgreSQL", args.db)]
        if not args.no_sqlite:
            targets.append(("SQLite file", f"sqlite:///{tmp}/plot.db"))
        for (label, db), routing in itertools.product(targets, args.routing.split(",")):
            rounds: dict[int, list[dict[str, float]]] = {n: [] for n in counts}
            for r in range(args.repeats):  # the counts in turn, so a slow spell hits them all
                for n in counts:
                    tag = f"{routing[0]}{r}"
                    found = measure(db, n, args.seconds, Path(tmp), tag, args.clients, routing)
                    rounds[n].append(found)
                    rate = found["per_s"]
                    print(
                        f"{label}, {routing} routing, x{n}, round {r + 1}: {rate:.1f} decides/s",
                        flush=True,
                    )
            medians = {n: _median_round(found) for n, found in rounds.items()}
            for n in counts:
                per_s = [found["per_s"] for found in rounds[n]]
                speedup = medians[n]["per_s"] / medians[counts[0]]["per_s"]
                rows.append((label, routing, n, medians[n], speedup, min(per_s), max(per_s)))
    print(f"\npolicy step alone (default plot, {FEATURES} features, B = {BATCH}): {step:.1f} ms")
    print(
        f"\nMedian of {args.repeats} rounds per row (decides/s of every round: min-max); "
        "speed-up = median / the first row's median."
        " Cores busy over the median round's window (of 2): the server processes, the database"
        " (PostgreSQL's processes; a SQLite file has none), the benchmark's own clients, and the"
        " whole machine."
        "\n\n| database | routing | processes | decides/s | rounds min-max | speed-up "
        "| decide p50 ms | decide p99 ms | cores: servers | database | clients | machine |"
        "\n|---|---|---|---|---|---|---|---|---|---|---|---|"
    )
    for label, routing, n, found, speedup, low, high in rows:
        print(
            f"| {label} | {routing} | {n} | {found['per_s']:.1f} | {low:.1f}-{high:.1f} "
            f"| {speedup:.2f}x "
            f"| {found['p50']:.0f} | {found['p99']:.0f} | {found['servers']:.2f} "
            f"| {found['database']:.2f} | {found['clients']:.2f} | {found['machine']:.2f} |"
        )


def _median_round(rounds: list[dict[str, float]]) -> dict[str, float]:
    """The round whose throughput is the median (its latencies with it)."""
    return sorted(rounds, key=lambda found: found["per_s"])[len(rounds) // 2]


if __name__ == "__main__":
    main()
