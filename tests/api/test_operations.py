"""Health, readiness, metrics, the request log, and the API key."""

from __future__ import annotations

import json
import logging
import re
import sqlite3

from alembic import command
from api_helpers import create_policy, decide, feedback, metric_samples
from sqlalchemy import create_engine, text

from service.db.migrate import alembic_config


def test_healthz_and_readyz(open_app, db_path):
    with open_app() as client:
        assert client.get("/healthz").json() == {"status": "ok"}
        assert client.get("/readyz").json() == {"status": "ready", "policies": 0}
        create_policy(client)
        decide(client, [[1.0, 2.0, 3.0]])
        assert client.get("/readyz").json() == {"status": "ready", "policies": 1}
        # the schema behind the code (another deploy rolled it back): up, but not ready
        command.downgrade(alembic_config(url=f"sqlite:///{db_path}"), "0002")
        response = client.get("/readyz")
        assert response.status_code == 503
        assert response.json()["detail"][0]["loc"] == ["database"]
        assert response.json()["detail"][0]["type"] == "not_ready"
        assert client.get("/healthz").status_code == 200


def test_readyz_loads_no_policy(open_app, db_path):
    """Readiness is two cheap queries: a policy that cannot be loaded does not make the server
    unready (its own requests answer 503 policy_unavailable)."""
    with open_app() as client:
        create_policy(client)
        decide(client, [[1.0, 2.0, 3.0]])
    with sqlite3.connect(db_path) as connection:
        connection.execute("UPDATE checkpoints SET state = x'00'")
    with open_app() as client:
        assert client.get("/readyz").json() == {"status": "ready", "policies": 1}
        response = client.post("/v1/policies/p/decide", json={"applicants": [[1.0, 2.0, 3.0]]})
        assert response.status_code == 503
        assert response.json()["detail"][0]["type"] == "policy_unavailable"


def _sample(text: str, name: str, **labels: str) -> float:
    for found, value in metric_samples(text, name):
        if all(found.get(k) == v for k, v in labels.items()):
            return value
    raise AssertionError(f"no sample {name} {labels}")


def test_metrics(client):
    create_policy(client)
    first = decide(client, [[1.0, 2.0, 3.0], [0.0, 1.0, 0.0], [1.0, 1.0, 1.0]])
    feedback(client, [(first[0]["decision_id"], True), (first[1]["decision_id"], False)])
    second = decide(client, [[1.0, 2.0, 3.0]])
    client.post("/v1/policies/p/decide", json={"applicants": []})
    response = client.get("/metrics")
    assert response.status_code == 200
    assert response.headers["content-type"].startswith("text/plain")
    text = response.text
    accepted = 3 + int(second[0]["accept"])
    exploratory = 3 + int(second[0]["exploratory"])
    assert _sample(text, "plot_decisions_total", policy="p") == 4
    assert _sample(text, "plot_accepts_total", policy="p") == accepted
    assert _sample(text, "plot_exploratory_accepts_total", policy="p") == exploratory
    assert _sample(text, "plot_outcomes_total", policy="p", source="client") == 2
    assert _sample(text, "plot_pending_decisions", policy="p") == accepted - 2
    assert _sample(text, "plot_decide_duration_seconds_count", policy="p") == 2
    route = "/v1/policies/{name}/decide"
    assert _sample(text, "plot_http_requests_total", route=route, status="200") == 2
    assert _sample(text, "plot_http_requests_total", route=route, status="422") == 1
    assert _sample(text, "plot_http_request_duration_seconds_count", route=route) == 3


def test_one_log_line_per_request(client, caplog):
    with caplog.at_level(logging.INFO, logger="service.access"):
        client.get("/healthz")
        client.get("/v1/policies/missing")
    lines = [r.getMessage() for r in caplog.records if r.name == "service.access"]
    assert len(lines) == 2
    assert re.fullmatch(r"GET /healthz 200 \d+\.\dms", lines[0])
    assert re.fullmatch(r"GET /v1/policies/missing 404 \d+\.\dms", lines[1])


def test_api_key(open_app):
    good = {"Authorization": "Bearer s3cret"}
    with open_app(api_key="s3cret") as client:
        body = {"name": "p", "algorithm": "greedy", "features": 2}
        for headers in (
            {},
            {"Authorization": "Bearer wrong"},
            {"Authorization": "Basic s3cret"},
            {"Authorization": "s3cret"},
        ):
            response = client.post("/v1/policies", json=body, headers=headers)
            assert response.status_code == 401
            assert response.headers["www-authenticate"] == "Bearer"
            assert response.json()["detail"][0]["loc"] == ["header", "authorization"]
        assert client.get("/v1/policies").json()["detail"][0]["type"] == "missing_api_key"
        assert client.post("/v1/policies", json=body, headers=good).status_code == 201
        # every route but the health checks
        for method, path in (
            ("GET", "/v1/policies"),
            ("GET", "/v1/policies/p"),
            ("POST", "/v1/policies/p/decide"),
            ("POST", "/decide"),
            ("POST", "/v1/feedback"),
            ("POST", "/feedback"),
            ("POST", "/v1/policies/p/feedback"),
            ("GET", "/v1/decisions/" + "0" * 32),
            ("GET", "/metrics"),
        ):
            assert client.request(method, path, json={}).status_code == 401, path
        assert client.get("/healthz").status_code == 200
        assert client.get("/readyz").status_code == 200
        decided = client.post(
            "/v1/policies/p/decide", json={"applicants": [[1.0, 2.0]]}, headers=good
        )
        assert decided.status_code == 200
        assert client.get("/metrics", headers=good).status_code == 200
        # the check comes before validation: a bad body without a key is still a 401
        assert client.post("/v1/feedback", json={"outcomes": []}).status_code == 401
    with open_app() as client:  # no key configured: open
        assert client.get("/v1/policies").status_code == 200
        assert client.get("/v1/policies", headers={"Authorization": "Bearer x"}).status_code == 200


def test_docs_and_unknown_routes(client):
    schema = client.get("/openapi.json").json()
    assert "/v1/policies/{name}/decide" in schema["paths"]
    decide_body = schema["components"]["schemas"]["DecideRequest"]
    assert decide_body["examples"][0]["applicants"]
    assert client.get("/docs").status_code == 200
    response = client.get("/v2/nothing")
    assert response.status_code == 404
    assert response.json()["detail"][0]["type"] == "not_found"
    assert client.get("/v1/decisions/" + "0" * 32).json()["detail"][0]["loc"] == [
        "path",
        "decision_id",
    ]


def test_plot_policies_created_before_laplaces_margin_keep_the_margin_they_had(
    open_app, database_url
):
    """Migration 0006: a policy is rebuilt from the hyper-parameters its creator gave and the
    code's defaults, and round 11 changed ``plot``'s default margin. Upgrading a database
    written before it pins ``margin_laplace: false`` into every plot policy that did not set
    it, so those go on deciding as they did; a plot policy that set it, and other algorithms,
    are untouched. Downgrading takes the pin out again."""
    with open_app() as client:
        create_policy(client, "old")
        create_policy(client, "chose", params={"margin_laplace": True})
        create_policy(client, "other", algorithm="greedy")
        decide(client, [[1.0, 2.0, 3.0]], "old")
    config = alembic_config(url=database_url)
    command.downgrade(config, "0005")  # a database as it was before round 11
    with open_app() as client:  # start-up upgrades to head
        listed = {p["name"]: p["params"] for p in client.get("/v1/policies").json()["policies"]}
        assert listed["old"]["margin_laplace"] is False
        assert listed["chose"]["margin_laplace"] is True
        assert "margin_laplace" not in listed["other"]
        decide(client, [[1.0, 2.0, 3.0]], "old")  # its checkpoint loads under the pinned margin
    command.downgrade(config, "0005")
    engine = create_engine(database_url)
    with engine.connect() as connection:
        rows = connection.execute(text("SELECT name, params FROM policies")).all()
    engine.dispose()
    params = {name: json.loads(p) if isinstance(p, str) else p for name, p in rows}
    assert "margin_laplace" not in params["old"] and params["chose"]["margin_laplace"] is True
