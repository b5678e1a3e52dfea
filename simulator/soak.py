"""A soak of several server processes on one database: clients at full speed, processes
SIGKILLed at random and restarted, then every acknowledged decision and outcome checked.

    python -m simulator.soak --db postgresql+psycopg://... --processes 3 --clients 8 --kills 20

What counts as acknowledged: a decide or feedback answered 200. A client whose request died with
its process retries it on another process: a decide with the same ``request_id`` (so it gets
the stored decisions if the first try was committed, a fresh decide if not), a feedback as is
(stored outcomes come back ``duplicate``). At the end, against a fresh process: every
acknowledged decision is stored with what was returned, every acknowledged outcome is stored,
no trained model version was handed out twice, and each policy's stats count at least the
decisions acknowledged (the suite's short soak also compares the counters with a recount).
"""

from __future__ import annotations

import argparse
import itertools
import random
import signal
import threading
import time
import uuid
from collections.abc import Iterator
from contextlib import ExitStack, contextmanager
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import httpx
import numpy as np

from simulator.server import Server, spawn_server

POLICY_PARAMS = {"steps": 5, "hidden": 8}


@dataclass
class SoakArgs:
    db: str
    """The database every process shares (PostgreSQL, or a SQLite file)."""
    processes: int = 3
    """Server processes running at once."""
    clients: int = 8
    """Client threads sending decides and feedback as fast as they are answered."""
    kills: int = 20
    """SIGKILLs of a random process (each restarted at once)."""
    interval_s: float = 1.0
    """Seconds between kills."""
    policies: int = 4
    """Policies the clients spread their requests over."""
    seed: int = 0
    """Seeds the clients' applicants and the killer's choices."""
    log_dir: Path = Path("runs/soak")
    """Where the servers' logs go."""


@dataclass
class SoakReport:
    decisions: int = 0
    outcomes: int = 0
    kills: int = 0
    retries: int = 0
    lost_decisions: int = 0
    lost_outcomes: int = 0
    duplicate_versions: int = 0
    stats_short: int = 0  # policies whose stats count fewer decisions than were acknowledged
    five_hundreds: int = 0
    wall_s: float = 0.0
    problems: list[str] = field(default_factory=list)

    @property
    def ok(self) -> bool:
        return not (
            self.lost_decisions
            or self.lost_outcomes
            or self.duplicate_versions
            or self.stats_short
            or self.five_hundreds
        )


class Fleet:
    """The running processes: start, SIGKILL and restart them; a random live URL for clients."""

    def __init__(self, args: SoakArgs):
        self.args = args
        self._stacks: list[ExitStack] = []
        self._servers: list[Server] = []
        self._lock = threading.Lock()
        args.log_dir.mkdir(parents=True, exist_ok=True)
        self._logs = itertools.count()

    def start_one(self) -> None:
        stack = ExitStack()
        log = self.args.log_dir / f"server-{next(self._logs)}.log"
        server = stack.enter_context(spawn_server(self.args.db, log_path=log))
        with self._lock:
            self._stacks.append(stack)
            self._servers.append(server)

    def kill_one(self, rng: random.Random) -> None:
        with self._lock:
            i = rng.randrange(len(self._servers))
            server, stack = self._servers.pop(i), self._stacks.pop(i)
        server.process.send_signal(signal.SIGKILL)
        server.process.wait()
        stack.close()

    def url(self, rng: random.Random) -> str:
        with self._lock:
            return rng.choice(self._servers).url

    def close(self) -> None:
        for stack in self._stacks:
            stack.close()


@contextmanager
def fleet(args: SoakArgs) -> Iterator[Fleet]:
    processes = Fleet(args)
    try:
        for _ in range(args.processes):
            processes.start_one()
        yield processes
    finally:
        processes.close()


def _label(x: list[float]) -> bool:
    return sum(x) > 0


class Client:
    """One client: decide on a random policy and process, then feed the accepted outcomes back;
    a request that dies with its process is retried on another one."""

    def __init__(self, processes: Fleet, seed: int, names: list[str], report: SoakReport):
        self.processes = processes
        self.rng = random.Random(seed)
        self.data = np.random.default_rng(seed)
        self.names = names
        self.report = report
        self.decisions: dict[str, dict[str, Any]] = {}
        self.outcomes: dict[str, bool] = {}
        self.retries = 0
        self.five_hundreds = 0

    def _post(self, path: str, body: dict[str, Any]) -> dict[str, Any] | None:
        for _ in range(50):
            try:
                response = httpx.post(self.processes.url(self.rng) + path, json=body, timeout=60)
            except httpx.TransportError:
                self.retries += 1
                time.sleep(0.05)
                continue
            if response.status_code >= 500:
                self.five_hundreds += 1
                self.report.problems.append(f"{path}: {response.status_code} {response.text}")
                return None
            if response.status_code != 200:
                self.report.problems.append(f"{path}: {response.status_code} {response.text}")
                return None
            result: dict[str, Any] = response.json()
            return result
        return None

    def run(self, stop: threading.Event) -> None:
        while not stop.is_set():
            name = self.rng.choice(self.names)
            batch = self.data.standard_normal((4, 3)).round(3).tolist()
            body = {"applicants": batch, "request_id": uuid.uuid4().hex}
            answer = self._post(f"/v1/policies/{name}/decide", body)
            if answer is None:
                continue
            decided = answer["decisions"]
            self.decisions.update({d["decision_id"]: {"policy": name, **d} for d in decided})
            outcomes = [
                {"decision_id": d["decision_id"], "repaid": _label(x)}
                for d, x in zip(decided, batch, strict=True)
                if d["accept"]
            ]
            if outcomes and self._post("/v1/feedback", {"outcomes": outcomes}) is not None:
                self.outcomes.update({o["decision_id"]: o["repaid"] for o in outcomes})


def run_soak(args: SoakArgs) -> SoakReport:
    """Start the fleet, run the clients and the killer, then check everything acknowledged."""
    report = SoakReport()
    started = time.perf_counter()
    killer = random.Random(args.seed)
    names = [f"soak{i}" for i in range(args.policies)]
    with fleet(args) as processes:
        for name in names:
            body = {"name": name, "algorithm": "plot", "features": 3, "params": POLICY_PARAMS}
            assert httpx.post(processes.url(killer) + "/v1/policies", json=body).is_success
        stop = threading.Event()
        clients = [Client(processes, args.seed + 1 + i, names, report) for i in range(args.clients)]
        threads = [threading.Thread(target=c.run, args=(stop,)) for c in clients]
        for thread in threads:
            thread.start()
        for _ in range(args.kills):
            time.sleep(args.interval_s)
            processes.kill_one(killer)
            report.kills += 1
            processes.start_one()
        stop.set()
        for thread in threads:
            thread.join(timeout=300)
        report.retries = sum(c.retries for c in clients)
        report.five_hundreds = sum(c.five_hundreds for c in clients)
        _check(processes.url(killer), clients, names, report)
    report.wall_s = time.perf_counter() - started
    return report


def _check(url: str, clients: list[Client], names: list[str], report: SoakReport) -> None:
    with httpx.Client(base_url=url, timeout=60) as http:
        for client in clients:
            for decision_id, returned in client.decisions.items():
                report.decisions += 1
                stored = http.get(f"/v1/decisions/{decision_id}")
                if stored.status_code != 200 or any(
                    stored.json()[k] != v for k, v in returned.items() if k != "policy"
                ):
                    report.lost_decisions += 1
            for decision_id, repaid in client.outcomes.items():
                report.outcomes += 1
                outcome = http.get(f"/v1/decisions/{decision_id}").json().get("outcome")
                if outcome is None or outcome["repaid"] != repaid:
                    report.lost_outcomes += 1
        ids_of: dict[tuple[str, int], set[str]] = {}
        for client in clients:
            for decision in client.decisions.values():
                key = (decision["policy"], decision["model_version"])
                ids_of.setdefault(key, set()).add(decision["decision_id"])
        # a trained version belongs to one decide: at most one batch of 4 decisions per version
        report.duplicate_versions = sum(
            1 for (_, version), ids in ids_of.items() if version > 0 and len(ids) > 4
        )
        for name in names:
            stats = http.get(f"/v1/policies/{name}").json()["stats"]
            if stats["decisions"] < sum(
                1 for c in clients for d in c.decisions.values() if d["policy"] == name
            ):
                report.stats_short += 1


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--db", required=True)
    for name in ("processes", "clients", "kills", "policies", "seed"):
        parser.add_argument(f"--{name}", type=int, default=getattr(SoakArgs, name))
    parser.add_argument("--interval-s", type=float, default=SoakArgs.interval_s)
    parser.add_argument("--log-dir", type=Path, default=SoakArgs.log_dir)
    args = SoakArgs(**vars(parser.parse_args()))
    report = run_soak(args)
    print(
        "| processes | clients | kills | decisions acked | outcomes acked | retries | "
        "lost decisions | lost outcomes | duplicate versions | 5xx | wall s |"
    )
    print("|---|---|---|---|---|---|---|---|---|---|---|")
    print(
        f"| {args.processes} | {args.clients} | {report.kills} | {report.decisions} | "
        f"{report.outcomes} | {report.retries} | {report.lost_decisions} | "
        f"{report.lost_outcomes} | {report.duplicate_versions} | {report.five_hundreds} | "
        f"{report.wall_s:.0f} |"
    )
    for problem in report.problems[:10]:
        print("problem:", problem)
    raise SystemExit(0 if report.ok else 1)


if __name__ == "__main__":
    main()
