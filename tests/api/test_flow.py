"""The main flow: create, decide, feedback, decide again; stats, audit records, default policy."""

from __future__ import annotations

import json

import numpy as np
from api_helpers import applicants, create_policy, decide, feedback, label, table_counts


def test_decide_feedback_decide_changes_version_and_predictions(client, db_path):
    created = create_policy(client, params={"seed": 3})
    assert created["stats"] == {
        "decisions": 0,
        "accepted": 0,
        "exploratory": 0,
        "outcomes": 0,
        "repaid": 0,
        "defaulted": 0,
        "pending": 0,
        "expired": 0,
        "model_version": 0,
        "reward": 0,
        "history": 0,
        "history_repaid": 0,
    }
    rng = np.random.default_rng(0)
    batch = applicants(rng, 16)
    first = decide(client, batch)
    assert len(first) == 16
    assert all(d["accept"] and d["model_version"] == 0 and d["p_base"] == 0.5 for d in first)
    assert len({d["decision_id"] for d in first}) == 16
    assert all(len(d["decision_id"]) == 32 for d in first)

    results = feedback(
        client, [(d["decision_id"], label(x)) for d, x in zip(first, batch, strict=True)]
    )
    assert [r["status"] for r in results] == ["recorded"] * 16
    assert [r["decision_id"] for r in results] == [d["decision_id"] for d in first]

    second = decide(client, batch)
    assert all(d["model_version"] == 1 for d in second)
    assert [d["p_base"] for d in second] != [d["p_base"] for d in first]
    # the model learnt the rule: higher repayment probability for the repaid ones
    p = np.array([d["p_base"] for d in second])
    y = np.array([label(x) for x in batch])
    assert p[y].mean() > p[~y].mean()
    for d in second:
        assert d["accept"] == (d["p_decide"] >= 0.5)
        assert not d["exploratory"] or d["p_base"] < 0.5

    third = decide(client, batch)
    assert all(d["model_version"] == 2 for d in third)

    stats = client.get("/v1/policies/p").json()["stats"]
    n_repaid = int(y.sum())
    accepted = 16 + sum(d["accept"] for d in second + third)
    assert stats == {
        "decisions": 48,
        "accepted": accepted,
        "exploratory": sum(d["exploratory"] for d in first + second + third),
        "outcomes": 16,
        "repaid": n_repaid,
        "defaulted": 16 - n_repaid,
        "pending": accepted - 16,
        "expired": 0,
        "model_version": 2,
        "reward": n_repaid - (16 - n_repaid),
        "history": 0,
        "history_repaid": 0,
    }
    assert table_counts(db_path) == {
        "policies": 1,
        "decisions": 48,
        "outcomes": 16,
        "checkpoints": 1,
    }


def test_feedback_statuses_duplicates_and_audit_record(client):
    create_policy(client)
    batch = [[0.5, 1.0, -2.0], [1.0, 1.0, 1.0]]
    first = decide(client, batch)
    a, b = first[0]["decision_id"], first[1]["decision_id"]

    assert [r["status"] for r in feedback(client, [(a, True), (a, True), (b, False)])] == [
        "recorded",
        "duplicate",
        "recorded",
    ]
    assert [r["status"] for r in feedback(client, [(b, False)])] == ["duplicate"]

    record = client.get(f"/v1/decisions/{a}").json()
    assert record["decision_id"] == a and record["policy"] == "p"
    assert record["applicant"] == batch[0]
    assert record["features"] == batch[0]
    for key in ("accept", "p_base", "p_decide", "exploratory", "pseudo_labelled", "model_version"):
        assert record[key] == first[0][key]
    assert record["state"] == "resolved"
    assert record["outcome"]["repaid"] is True and record["outcome"]["source"] == "client"
    assert record["outcome"]["received_at"] >= record["created_at"]
    assert record["expired_at"] is None

    pending = decide(client, batch)[0]["decision_id"]
    record = client.get(f"/v1/decisions/{pending}").json()
    assert record["outcome"] is None and record["state"] in ("pending", "rejected")


def test_per_policy_feedback_and_listing(client):
    create_policy(client, "one")
    create_policy(client, "two", features=2, algorithm="greedy")
    one = decide(client, [[1.0, 2.0, 3.0]], "one")[0]["decision_id"]
    two = decide(client, [[1.0, 2.0]], "two")[0]["decision_id"]
    response = client.post(
        "/v1/policies/two/feedback", json={"outcomes": [{"decision_id": two, "repaid": True}]}
    )
    assert response.status_code == 200
    assert response.json()["results"] == [{"decision_id": two, "status": "recorded"}]
    # an item of another policy through a policy's route: 404 naming it, nothing stored
    response = client.post(
        "/v1/policies/two/feedback",
        json={
            "outcomes": [{"decision_id": two, "repaid": True}, {"decision_id": one, "repaid": True}]
        },
    )
    assert response.status_code == 404
    assert response.json()["detail"][0]["loc"] == ["body", "outcomes", 1, "decision_id"]
    assert client.get(f"/v1/decisions/{one}").json()["outcome"] is None

    listed = client.get("/v1/policies").json()["policies"]
    assert [p["name"] for p in listed] == ["one", "two"]
    assert [p["algorithm"] for p in listed] == ["plot", "greedy"]
    assert listed[1]["stats"]["outcomes"] == 1 and listed[0]["stats"]["outcomes"] == 0
    assert listed[0]["params"] == {"steps": 5, "clone_steps": 10, "hidden": 8}


def test_every_algorithm_serves(client):
    for i, algorithm in enumerate(["plot", "greedy", "egreedy", "neuralucb", "neural_linucb"]):
        create_policy(client, algorithm, algorithm=algorithm, params={"seed": i})
        first = decide(client, [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0]], algorithm)
        feedback(client, [(first[0]["decision_id"], True), (first[1]["decision_id"], False)])
        second = decide(client, [[1.0, 0.0, 0.0]], algorithm)
        assert second[0]["model_version"] == 1, algorithm
        assert client.get(f"/v1/policies/{algorithm}").json()["stats"]["outcomes"] == 2


def test_default_policy_serves_decide_and_feedback(open_app, db_path):
    default = {"name": "default", "algorithm": "plot", "features": 2, "params": {"steps": 5}}
    with open_app(default_policy=json.dumps(default)) as client:
        first = client.post("/decide", json={"applicants": [[1.0, 2.0]]})
        assert first.status_code == 200
        decision_id = first.json()["decisions"][0]["decision_id"]
        response = client.post(
            "/feedback", json={"outcomes": [{"decision_id": decision_id, "repaid": True}]}
        )
        assert response.json()["results"][0]["status"] == "recorded"
        assert client.get("/v1/policies/default").json()["stats"]["outcomes"] == 1
    # a restart finds it: not created twice, state kept
    with open_app(default_policy=json.dumps(default)) as client:
        assert len(client.get("/v1/policies").json()["policies"]) == 1
        second = client.post("/decide", json={"applicants": [[1.0, 2.0]]}).json()
        assert second["decisions"][0]["model_version"] == 1
    # no default policy configured: POST /decide is a 404 in the error shape
    with open_app() as client:
        response = client.post("/decide", json={"applicants": [[1.0, 2.0]]})
        assert response.status_code == 404
        assert response.json()["detail"][0]["type"] == "not_found"
