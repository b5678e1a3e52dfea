"""Concurrent clients on one policy, and a responsive server while a model trains."""

from __future__ import annotations

import threading
import time
from concurrent.futures import ThreadPoolExecutor

import numpy as np
from api_helpers import applicants, create_policy, decide, feedback, label, table_counts


def test_concurrent_clients_on_one_policy_lose_nothing(open_app, db_path):
    n_clients, rounds, batch_size = 4, 6, 4
    statuses: list[int] = []
    acked_decisions: list[str] = []
    acked_outcomes: dict[str, bool] = {}
    lock = threading.Lock()

    def client_loop(client, seed):
        rng = np.random.default_rng(seed)
        previous: list[tuple[str, bool]] = []
        for _ in range(rounds):
            batch = applicants(rng, batch_size)
            response = client.post("/v1/policies/p/decide", json={"applicants": batch})
            decisions = response.json().get("decisions", [])
            outcomes = [{"decision_id": d, "repaid": r} for d, r in previous]
            answer = client.post("/v1/feedback", json={"outcomes": outcomes}) if outcomes else None
            with lock:
                statuses.append(response.status_code)
                acked_decisions.extend(d["decision_id"] for d in decisions)
                if answer is not None:
                    statuses.append(answer.status_code)
                    if answer.status_code == 200:
                        acked_outcomes.update(previous)
            previous = [
                (d["decision_id"], label(x))
                for d, x in zip(decisions, batch, strict=True)
                if d["accept"]
            ]

    with open_app() as client:
        create_policy(client, params={"seed": 4})
        with ThreadPoolExecutor(n_clients) as pool:
            for future in [pool.submit(client_loop, client, s) for s in range(n_clients)]:
                future.result()
        stats = client.get("/v1/policies/p").json()["stats"]
        versions = [
            client.get(f"/v1/decisions/{d}").json()["model_version"] for d in acked_decisions
        ]

    assert statuses and all(s == 200 for s in statuses), statuses
    total = n_clients * rounds * batch_size
    assert len(set(acked_decisions)) == total
    assert stats["decisions"] == total and stats["outcomes"] == len(acked_outcomes)
    assert table_counts(db_path)["decisions"] == total
    # decides were serialised: the model versions of the batches are all different and
    # consecutive from the first trained one on
    trained = sorted({v for v in versions if v > 0})
    assert trained == list(range(1, len(trained) + 1))
    # and the stored state reloads to what the live one was
    with open_app() as client:
        for decision_id, repaid in list(acked_outcomes.items())[:10]:
            record = client.get(f"/v1/decisions/{decision_id}").json()
            assert record["outcome"]["repaid"] == repaid
        assert client.get("/v1/policies/p").json()["stats"] == stats


def test_health_and_other_policies_stay_responsive_while_a_model_trains(client):
    create_policy(client, "heavy", params={"steps": 7_500})  # x2: the screen
    create_policy(client, "light")
    first = decide(client, [[1.0, 2.0, 3.0], [-1.0, 0.0, 0.0]], "heavy")
    feedback(client, [(first[0]["decision_id"], True), (first[1]["decision_id"], False)])

    timing: dict[str, float] = {}

    def heavy_decide():
        started = time.perf_counter()
        decide(client, [[0.0, 1.0, 0.0]], "heavy")
        timing["heavy"] = time.perf_counter() - started

    worker = threading.Thread(target=heavy_decide)
    worker.start()
    latencies, light_done_while_training = [], False
    deadline = time.monotonic() + 60
    while worker.is_alive() and time.monotonic() < deadline:
        started = time.perf_counter()
        assert client.get("/healthz").json() == {"status": "ok"}
        latencies.append(time.perf_counter() - started)
        if not light_done_while_training:
            decide(client, [[0.0, 0.0, 1.0]], "light")
            light_done_while_training = worker.is_alive()
    worker.join()
    assert timing["heavy"] > 0.2
    assert light_done_while_training
    assert len(latencies) >= 3
    assert max(latencies) < timing["heavy"] / 2
