"""The decide idempotency key, GET /v1/policies by pages, constant-time stats, the bound on
live policies."""

from __future__ import annotations

import time

import numpy as np
from api_helpers import applicants, create_policy, decide, feedback, label

from service.db.session import create_db_engine
from service.db.store import Store


def test_a_retried_decide_returns_the_stored_decisions(client):
    create_policy(client)
    rng = np.random.default_rng(0)
    first = applicants(rng, 6)
    body = {"applicants": first, "request_id": "loan-batch:2026-12-14.1"}
    answer = client.post("/v1/policies/p/decide", json=body).json()["decisions"]
    feedback(client, [(d["decision_id"], label(x)) for d, x in zip(answer, first, strict=True)
                      if d["accept"]])  # fmt: skip
    decide(client, applicants(rng, 6))  # the policy moves on (trains)
    again = client.post("/v1/policies/p/decide", json=body)
    assert again.status_code == 200
    assert again.json()["decisions"] == answer  # same ids, same decisions, nothing new
    stats = client.get("/v1/policies/p").json()["stats"]
    assert stats["decisions"] == 12
    # the same key with other applicants: refused, nothing stored
    other = client.post("/v1/policies/p/decide", json={**body, "applicants": applicants(rng, 6)})
    assert other.status_code == 409
    assert other.json()["detail"][0]["loc"] == ["body", "request_id"]
    assert client.get("/v1/policies/p").json()["stats"]["decisions"] == 12
    # a key is per policy
    create_policy(client, "q")
    assert client.post("/v1/policies/q/decide", json=body).json()["decisions"] != answer


def test_policies_come_in_pages(client):
    for i in range(5):
        create_policy(client, f"p{i}")
    page = client.get("/v1/policies", params={"limit": 2}).json()
    names = [p["name"] for p in page["policies"]]
    while page["next"] is not None:
        page = client.get("/v1/policies", params={"limit": 2, "after": page["next"]}).json()
        names += [p["name"] for p in page["policies"]]
    assert names == [f"p{i}" for i in range(5)]
    assert client.get("/v1/policies").json()["next"] is None
    assert client.get("/v1/policies", params={"limit": 0}).status_code == 422
    assert client.get("/v1/policies", params={"limit": 5000}).status_code == 422


def test_stats_are_counters_equal_to_a_recount(open_app, database_url):
    """Every write keeps the counters; they equal the rows counted afresh (deadline drops and
    defaults, history, feedback)."""
    rng = np.random.default_rng(1)
    with open_app() as client:
        create_policy(client, outcome_deadline_seconds=0.001, deadline_action="drop")
        create_policy(client, "d", outcome_deadline_seconds=0.001, deadline_action="default")
        for name in ("p", "d"):
            batch = applicants(rng, 8)
            decided = decide(client, batch, name)
            half = [(d["decision_id"], label(x)) for d, x in zip(decided, batch, strict=True)][:4]
            feedback(client, [o for o, d in zip(half, decided, strict=False) if d["accept"]])
            time.sleep(0.01)
            decide(client, applicants(rng, 8), name)  # the rest are overdue now
            loans = [{"applicant": x, "repaid": label(x)} for x in applicants(rng, 5)]
            assert client.post(f"/v1/policies/{name}/history", json={"loans": loans}).is_success
        store = Store(create_db_engine(database_url))
        for name in ("p", "d"):
            record = store.get_policy(name)
            assert record is not None
            stats = store.policy_stats(record.id)
            assert stats == store.recount_stats(record.id)
            assert stats.history == 5 and stats.decisions == 16
        assert store.policy_stats(store.get_policy("p").id).expired > 0  # type: ignore[union-attr]
        store.engine.dispose()


def test_live_policies_are_bounded(open_app):
    """With room for 2 policies in memory, a third evicts the least recently used; it reloads
    on its next request and goes on from the stored state."""
    rng = np.random.default_rng(2)
    with open_app(max_live_policies=2) as client:
        for name in ("a", "b", "c"):
            create_policy(client, name)
            batch = applicants(rng, 4)
            decided = decide(client, batch, name)
            feedback(client, [(d["decision_id"], label(x))
                              for d, x in zip(decided, batch, strict=True)])  # fmt: skip
        live = client.app.state.engine.live  # type: ignore[attr-defined]
        assert sorted(live._live) == ["b", "c"]
        again = decide(client, applicants(rng, 4), "a")
        assert again[0]["model_version"] == 1  # trained on what it had learnt before eviction
        assert sorted(live._live) == ["a", "c"]
