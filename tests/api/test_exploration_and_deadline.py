"""The per-batch exploration budget and the outcome deadline (default and drop)."""

from __future__ import annotations

from datetime import UTC, datetime, timedelta

import numpy as np
from api_helpers import TestClient, create_policy, decide, feedback, table_counts

from service.core import clock
from service.core.config import Settings
from service.main import create_app

# every base reject is pseudo-labelled (no margin), so a policy that has learnt to reject
# everyone still explores: what the budget has to cap
LEARNING = {"epsilon": 1.0, "margin": None, "steps": 30, "clone_steps": 60, "lr": 0.05, "seed": 2}


def test_exploration_budget_is_respected(client):
    rng = np.random.default_rng(3)
    create_policy(client, "capped", params=LEARNING, max_exploratory=2)
    create_policy(client, "free", params=LEARNING)
    exploratory = {"capped": [], "free": []}
    for _ in range(4):
        batch = np.round(rng.normal(size=(12, 3)), 3).tolist()
        for name in exploratory:
            decisions = decide(client, batch, name)
            exploratory[name].append(sum(d["exploratory"] for d in decisions))
            assert all(not d["exploratory"] or d["accept"] for d in decisions)
            # every accept is repaid=False: the base model learns to reject everyone, so
            # PLOT's accepts (epsilon=1) are all optimism
            feedback(client, [(d["decision_id"], False) for d in decisions if d["accept"]])
    assert max(exploratory["capped"]) <= 2
    assert exploratory["capped"][0] == 2  # the cold start's accept-all batch is capped too
    assert max(exploratory["free"][1:]) > 2  # the budget did bite
    stats = client.get("/v1/policies/capped").json()
    assert stats["max_exploratory"] == 2
    assert stats["stats"]["exploratory"] == sum(exploratory["capped"])


def test_deadline_default_counts_overdue_loans_as_defaults(client, db_path):
    # 1 µs: every pending loan of an earlier request is overdue at the next decide.
    create_policy(client, "d", outcome_deadline_seconds=1e-6, deadline_action="default")
    create_policy(client, "late", outcome_deadline_seconds=3600, deadline_action="default")
    first = decide(client, [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]], "d")
    decide(client, [[1.0, 0.0, 0.0]], "late")
    assert all(d["accept"] for d in first)
    feedback(client, [(first[0]["decision_id"], True)])  # in time: a client outcome

    second = decide(client, [[1.0, 1.0, 1.0]], "d")
    assert second[0]["model_version"] == 1  # trained on 1 client outcome + 2 defaults
    stats = client.get("/v1/policies/d").json()["stats"]
    assert stats["outcomes"] == 3 and stats["defaulted"] == 2 and stats["repaid"] == 1
    assert stats["pending"] == int(second[0]["accept"]) and stats["expired"] == 0
    record = client.get(f"/v1/decisions/{first[1]['decision_id']}").json()
    assert record["state"] == "resolved"
    assert record["outcome"]["repaid"] is False and record["outcome"]["source"] == "deadline"

    # the client's outcome, later: the same as the default is a duplicate, another one is 409
    assert feedback(client, [(first[1]["decision_id"], False)])[0]["status"] == "duplicate"
    counts = table_counts(db_path)
    response = client.post(
        "/v1/feedback",
        json={"outcomes": [{"decision_id": first[2]["decision_id"], "repaid": True}]},
    )
    assert response.status_code == 409
    assert response.json()["detail"][0]["loc"] == ["body", "outcomes", 0, "repaid"]
    assert "deadline" in response.json()["detail"][0]["msg"]
    assert table_counts(db_path) == counts

    # a deadline an hour away resolves nothing
    decide(client, [[1.0, 0.0, 0.0]], "late")
    assert client.get("/v1/policies/late").json()["stats"]["outcomes"] == 0


def test_deadline_drop_expires_overdue_loans_without_learning_them(client):
    create_policy(client, "d", outcome_deadline_seconds=1e-6, deadline_action="drop")
    first = decide(client, [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0]], "d")
    second = decide(client, [[1.0, 1.0, 1.0]], "d")
    assert second[0]["model_version"] == 0  # nothing learnt: still the cold start
    stats = client.get("/v1/policies/d").json()["stats"]
    assert stats["expired"] == 2 and stats["outcomes"] == 0 and stats["pending"] == 1
    record = client.get(f"/v1/decisions/{first[0]['decision_id']}").json()
    assert record["state"] == "expired" and record["expired_at"] is not None
    assert record["outcome"] is None
    response = client.post(
        "/v1/feedback",
        json={"outcomes": [{"decision_id": first[0]["decision_id"], "repaid": True}]},
    )
    assert response.status_code == 409
    assert response.json()["detail"][0]["type"] == "expired"
    assert client.get("/v1/policies/d").json()["stats"]["outcomes"] == 0


class _TwoHoursAhead(datetime):
    """This process's clock, two hours fast (a replica whose clock is wrong)."""

    @classmethod
    def now(cls, tz=None):  # type: ignore[override]
        return datetime.now(tz) + timedelta(hours=2)


def test_deadlines_and_stamps_use_the_databases_clock(postgres_url, monkeypatch):
    """On PostgreSQL, decisions are stamped and deadlines measured by the database's clock:
    a process whose own clock is two hours fast neither resolves another's loans early (an
    hour's deadline) nor stamps its decisions in the future."""
    with TestClient(create_app(Settings(database_url=postgres_url))) as client:
        create_policy(client, "d", outcome_deadline_seconds=3600, deadline_action="default")
        first = decide(client, [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0]], "d")
        monkeypatch.setattr(clock, "datetime", _TwoHoursAhead)
        assert clock.utcnow() - datetime.now(UTC) > timedelta(hours=1)  # the skew is in place
        second = decide(client, [[1.0, 1.0, 1.0]], "d")
        stats = client.get("/v1/policies/d").json()["stats"]
        stamped = client.get(f"/v1/decisions/{second[0]['decision_id']}").json()["created_at"]
        feedback(client, [(first[0]["decision_id"], True)])
        received = client.get(f"/v1/decisions/{first[0]['decision_id']}").json()["outcome"]
    assert second[0]["model_version"] == 0  # nothing resolved, nothing learnt
    assert stats["outcomes"] == 0 and stats["pending"] == 2 + int(second[0]["accept"])
    assert all(d["accept"] for d in first)
    for stamp in (stamped, received["received_at"]):  # a decide's and a feedback's
        assert abs(datetime.fromisoformat(stamp) - datetime.now(UTC)) < timedelta(minutes=5)
