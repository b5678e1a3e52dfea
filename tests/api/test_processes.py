"""Several server processes on one database act as one (docs/SERVICE.md, "Several processes").

Real ``plot-server`` subprocesses on the test's database (PostgreSQL, and a SQLite file: the same
protocol holds across the processes of one machine), driven over HTTP.
"""

from __future__ import annotations

import itertools
import signal
import threading
import time
from collections.abc import Iterator
from contextlib import ExitStack, contextmanager
from pathlib import Path
from typing import Any

import httpx
import numpy as np
import pytest
from api_helpers import FAST, FAST_CLONE, TestClient, applicants, label, metric_samples

from service.core.config import Settings
from service.db.session import create_db_engine
from service.db.store import Store
from service.main import create_app
from simulator.server import spawn_server
from simulator.soak import SoakArgs, run_soak

# "named" freezes its scaling statistics at its first decide, in whichever process serves it
NAMED = {"fields": [{"name": name, "type": "numeric"} for name in "abc"]}
POLICIES = {
    "plot": {"algorithm": "plot", "features": 3, "params": {**FAST, **FAST_CLONE, "seed": 3}},
    "ucb": {"algorithm": "neuralucb", "features": 3, "params": {**FAST, "seed": 4}},
    "named": {"algorithm": "plot", "schema": NAMED, "params": {**FAST, **FAST_CLONE, "seed": 5}},
}
PENDING = "plot_pending_decisions"
# what must be equal, bit for bit, whichever process decided
COMPARED = ("accept", "p_base", "p_decide", "exploratory", "pseudo_labelled", "model_version")


@contextmanager
def servers(database_url: str, n: int, log_dir: Path) -> Iterator[list[str]]:
    with ExitStack() as stack:
        urls = [
            stack.enter_context(spawn_server(database_url, log_path=log_dir / f"s{i}.log")).url
            for i in range(n)
        ]
        yield urls


def as_sent(name: str, batch: list[list[float]]) -> list[Any]:
    """The applicants as the policy takes them: objects of NAMED's fields for "named"."""
    return [dict(zip("abc", x, strict=True)) for x in batch] if name == "named" else batch


def create_policies(http: httpx.Client | TestClient) -> None:
    for name, body in POLICIES.items():
        response = http.post("/v1/policies", json={"name": name, **body})
        assert response.status_code == 201, response.text


def play(clients: list[Any], steps: int = 10) -> list[dict[str, Any]]:
    """A seeded sequence: each step decides a batch per policy on one client (round-robin),
    and sends the previous step's outcomes of both policies in one feedback request to the
    next client. Returns every decision, in order."""
    rng = np.random.default_rng(11)
    decided: list[dict[str, Any]] = []
    previous: list[dict[str, Any]] = []
    for step in range(steps):
        http = clients[step % len(clients)]
        outcomes: list[dict[str, Any]] = []
        for name in POLICIES:
            batch = applicants(rng, 8)
            sent = as_sent(name, batch)
            response = http.post(f"/v1/policies/{name}/decide", json={"applicants": sent})
            assert response.status_code == 200, response.text
            for decision, x in zip(response.json()["decisions"], batch, strict=True):
                decided.append({"policy": name, **decision})
                if decision["accept"]:
                    outcomes.append({"decision_id": decision["decision_id"], "repaid": label(x)})
        if previous:
            answer = clients[(step + 1) % len(clients)].post(
                "/v1/feedback", json={"outcomes": previous}
            )
            assert answer.status_code == 200, answer.text
        previous = outcomes
    return decided


def test_three_processes_decide_as_one(database_url, tmp_path):
    """Round-robin over 3 processes gives the decisions of one process, bit for bit, with
    model versions that strictly increase."""
    reference_settings = Settings(database_url=f"sqlite:///{tmp_path / 'one.db'}")
    with TestClient(create_app(reference_settings)) as one:
        create_policies(one)
        expected = play([one])
    with servers(database_url, 3, tmp_path) as urls:
        clients = [httpx.Client(base_url=url, timeout=60) for url in urls]
        create_policies(clients[0])
        got = play(clients)
        stats = {name: clients[2].get(f"/v1/policies/{name}").json()["stats"] for name in POLICIES}
        gauges = [
            {s["policy"]: v for s, v in metric_samples(c.get("/metrics").text, PENDING)}
            for c in clients
        ]
    assert [[d[k] for k in COMPARED] for d in got] == [[d[k] for k in COMPARED] for d in expected]
    # the pending gauge is the database's, the same on every process (outcomes landed on all)
    assert gauges == [{name: stats[name]["pending"] for name in POLICIES}] * 3
    for name in POLICIES:
        mine = [d["model_version"] for d in got if d["policy"] == name]
        trained = [v for v in mine[::8] if v > 0]  # one per batch of 8
        assert len(trained) >= 7 and all(a < b for a, b in itertools.pairwise(trained))
        assert stats[name]["decisions"] == len(mine)


# With a deadline so short that every decide resolves the loans still pending, in whichever
# process it runs: two processes resolving the same overdue loans was a 500 before the lock.
DEADLINED = {
    "late": {
        "algorithm": "greedy",
        "features": 3,
        "params": FAST,
        "outcome_deadline_seconds": 0.001,
        "deadline_action": "default",
    }
}


def test_concurrent_clients_on_three_processes(database_url, tmp_path):
    """6 clients at once on random processes and three policies (one resolving overdue loans
    at every decide): no 5xx, no model version handed out twice, and the counters equal a
    recount of the rows."""
    errors: list[str] = []
    everyone = {**POLICIES, **DEADLINED}
    batches: dict[str, list[int]] = {name: [] for name in everyone}
    lock = threading.Lock()

    def client(urls: list[str], seed: int) -> None:
        rng = np.random.default_rng(seed)
        https = [httpx.Client(base_url=url, timeout=120) for url in urls]
        for _ in range(6):
            name = list(everyone)[int(rng.integers(len(everyone)))]
            batch = applicants(rng, 4)
            sent = as_sent(name, batch)
            response = https[int(rng.integers(3))].post(
                f"/v1/policies/{name}/decide", json={"applicants": sent}
            )
            if response.status_code != 200:
                errors.append(response.text)
                return
            decisions = response.json()["decisions"]
            with lock:
                batches[name].append(decisions[0]["model_version"])
            outcomes = [
                {"decision_id": d["decision_id"], "repaid": label(x)}
                for d, x in zip(decisions, batch, strict=True)
                if d["accept"]
            ]
            if outcomes and name != "late":  # "late" gets its defaults from the deadline
                answer = https[int(rng.integers(3))].post(
                    "/v1/feedback", json={"outcomes": outcomes}
                )
                if answer.status_code != 200:
                    errors.append(answer.text)

    with servers(database_url, 3, tmp_path) as urls:
        create_policies(httpx.Client(base_url=urls[0]))
        body = {"name": "late", **DEADLINED["late"]}
        assert httpx.post(f"{urls[0]}/v1/policies", json=body).status_code == 201
        threads = [threading.Thread(target=client, args=(urls, s)) for s in range(6)]
        for thread in threads:
            thread.start()
        for thread in threads:
            thread.join(timeout=600)
        assert not errors, errors[:3]
        store = Store(create_db_engine(database_url))
        for name in everyone:
            trained = [v for v in batches[name] if v > 0]
            assert len(trained) == len(set(trained)), sorted(trained)
            record = store.get_policy(name)
            assert record is not None
            assert store.policy_stats(record.id) == store.recount_stats(record.id)
            assert store.policy_stats(record.id).decisions == 4 * len(batches[name])
        store.engine.dispose()


def test_sqlite_lock_files_sit_beside_the_database(database_url, db_path, tmp_path):
    """On a SQLite file the processes' policy locks are flock files beside it."""
    with servers(database_url, 1, tmp_path) as (url,):
        http = httpx.Client(base_url=url)
        create_policies(http)
        assert http.post("/v1/policies/plot/decide", json={"applicants": [[0, 0, 0]]}).is_success
    locks = db_path.parent / f"{db_path.name}.locks"
    assert sorted(p.name for p in locks.iterdir()) == ["0.lock", "1.lock"]


def test_sigterm_finishes_the_request_in_flight(tmp_path):
    """Graceful shutdown: SIGTERM while a decide trains; the decide is answered, new
    connections are refused, the process exits 0 and the decide is stored."""
    db = f"sqlite:///{tmp_path / 'plot.db'}"
    with spawn_server(db, log_path=tmp_path / "server.log") as server:
        http = httpx.Client(base_url=server.url, timeout=120)
        slow = {"steps": 10_000, "hidden": 8}  # a decide that trains for a second or more
        assert http.post(
            "/v1/policies", json={"name": "p", "algorithm": "greedy", "features": 3, "params": slow}
        ).is_success
        rng = np.random.default_rng(0)
        batch = applicants(rng, 8)
        decided = http.post("/v1/policies/p/decide", json={"applicants": batch}).json()
        outcomes = [{"decision_id": d["decision_id"], "repaid": label(x)}
                    for d, x in zip(decided["decisions"], batch, strict=True)]  # fmt: skip
        assert http.post("/v1/feedback", json={"outcomes": outcomes}).is_success
        answer: list[httpx.Response] = []
        request = threading.Thread(
            target=lambda: answer.append(
                http.post("/v1/policies/p/decide", json={"applicants": applicants(rng, 4)})
            )
        )
        request.start()
        time.sleep(0.3)  # the decide is training
        server.process.send_signal(signal.SIGTERM)
        time.sleep(0.2)
        with pytest.raises(httpx.TransportError):
            httpx.get(f"{server.url}/healthz", timeout=2)
        request.join(timeout=120)
        assert answer and answer[0].status_code == 200, answer
        assert server.process.wait(timeout=60) == 0
    with spawn_server(db, log_path=tmp_path / "server.log") as server:
        stats = httpx.get(f"{server.url}/v1/policies/p").json()["stats"]
        assert stats["decisions"] == 12 and stats["model_version"] == 1


def test_plot_server_workers(tmp_path):
    """``plot-server --workers 2``: two processes of the app on one port, one database."""
    db = f"sqlite:///{tmp_path / 'plot.db'}"
    with spawn_server(db, ["--workers", "2"], log_path=tmp_path / "server.log") as server:
        pid = server.process.pid
        deadline = time.monotonic() + 60
        while len(_children(pid)) < 2 and time.monotonic() < deadline:
            time.sleep(0.2)
        assert len(_children(pid)) >= 2
        http = httpx.Client(base_url=server.url, timeout=60)
        create_policies(http)
        got = play([http], steps=4)
        assert len(got) == 4 * 8 * len(POLICIES)


def _children(pid: int) -> list[int]:
    text = Path(f"/proc/{pid}/task/{pid}/children").read_text()
    return [int(child) for child in text.split()]


def test_short_soak_loses_nothing(database_url, tmp_path):
    """The soak (simulator/soak.py; `make soak` runs the long one): 3 processes, 4 clients, 3
    SIGKILLs with restarts; every acknowledged decision and outcome is stored."""
    report = run_soak(
        SoakArgs(database_url, processes=3, clients=4, kills=3, interval_s=2.0, log_dir=tmp_path)
    )
    assert report.ok, report
    assert report.kills == 3 and report.decisions > 0 and report.outcomes > 0
    store = Store(create_db_engine(database_url))
    for record in store.list_policies():
        assert store.policy_stats(record.id) == store.recount_stats(record.id)
    store.engine.dispose()
