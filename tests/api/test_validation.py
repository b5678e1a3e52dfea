"""Every bad input gets its status, names the field or item, and leaves the database unchanged."""

from __future__ import annotations

import json

import pytest
from api_helpers import TestClient, create_policy, db_dump, decide, feedback

from service.core.config import Settings
from service.main import create_app

SCHEMA = {
    "fields": [
        {"name": "age", "type": "numeric"},
        {"name": "job", "type": "categorical", "categories": ["admin", "services"]},
    ]
}


@pytest.fixture(scope="module")
def served_app(tmp_path_factory):
    """An app with a vector policy "p" (3 features) and a schema policy "s", a decided batch on
    each, a recorded outcome, and a rejected decision (policy "closed": max_exploratory=0
    rejects the cold start's accept-all batch)."""
    # Module-scoped: every request of this module must leave the database as it found it.
    path = tmp_path_factory.mktemp("validation") / "plot.db"
    settings = Settings(
        database_url=f"sqlite:///{path}",
        max_batch=4,
        max_body_bytes=4000,
        max_outcomes_per_request=3,
    )
    with TestClient(create_app(settings)) as client:
        create_policy(client, "p")
        create_policy(client, "s", features=None, schema=SCHEMA)
        create_policy(client, "closed", max_exploratory=0)
        vector = decide(client, [[1.0, 2.0, 3.0], [0.0, -1.0, 1.0]], "p")
        decide(client, [{"age": 30, "job": "admin"}, {"age": 50, "job": "services"}], "s")
        rejected = decide(client, [[1.0, 1.0, 1.0]], "closed")[0]
        assert not rejected["accept"]
        feedback(client, [(vector[0]["decision_id"], True)])
        ids = {
            "repaid": vector[0]["decision_id"],
            "pending": vector[1]["decision_id"],
            "rejected": rejected["decision_id"],
        }
        yield client, ids, path


@pytest.fixture
def served(served_app):
    client, ids, _ = served_app
    return client, ids


@pytest.fixture
def served_db(served_app):
    return served_app[2]


def _raw(client, path, text):
    return client.post(path, content=text.encode(), headers={"content-type": "application/json"})


DECIDE_P, DECIDE_S = "/v1/policies/p/decide", "/v1/policies/s/decide"

# (path, body: a JSON-able object or raw JSON text, status, loc of the first error, type)
# fmt: off
BAD_REQUESTS = [
    # wrong feature count
    (DECIDE_P, {"applicants": [[1.0, 2.0]]}, 422, ["body", "applicants", 0], "too_short"),
    (DECIDE_P, {"applicants": [[1.0, 2.0, 3.0], [1.0, 2.0, 3.0, 4.0]]}, 422,
     ["body", "applicants", 1], "too_long"),
    # NaN and infinities, as Python's json parser accepts them
    (DECIDE_P, '{"applicants": [[1.0, NaN, 3.0]]}', 422, ["body", "applicants", 0, 1],
     "finite_number"),
    (DECIDE_P, '{"applicants": [[Infinity, 1.0, 3.0]]}', 422, ["body", "applicants", 0, 0],
     "finite_number"),
    (DECIDE_P, '{"applicants": [[1.0, 1.0, -Infinity]]}', 422, ["body", "applicants", 0, 2],
     "finite_number"),
    (DECIDE_P, {"applicants": [[1.0, 1e300, 3.0]]}, 422, ["body", "applicants", 0, 1],
     "value_out_of_range"),
    # non-numbers
    (DECIDE_P, {"applicants": [[1.0, "2.0", 3.0]]}, 422, ["body", "applicants", 0, 1],
     "float_type"),
    (DECIDE_P, {"applicants": [[1.0, True, 3.0]]}, 422, ["body", "applicants", 0, 1],
     "float_type"),
    (DECIDE_P, {"applicants": [[1.0, None, 3.0]]}, 422, ["body", "applicants", 0, 1],
     "float_type"),
    (DECIDE_P, {"applicants": [{"a": 1.0}]}, 422, ["body", "applicants", 0], "list_type"),
    # empty and oversized batches (max_batch=4), a missing or misspelt key, broken JSON
    (DECIDE_P, {"applicants": []}, 422, ["body", "applicants"], "too_short"),
    (DECIDE_P, {"applicants": [[1.0, 2.0, 3.0]] * 5}, 422, ["body", "applicants"], "too_long"),
    (DECIDE_P, {"applicant": [[1.0, 2.0, 3.0]]}, 422, ["body", "applicants"], "missing"),
    (DECIDE_P, '{"applicants": [[1.0, 2.0, 3.0]', 422, ["body", 31], "json_invalid"),
    # schema policies: missing, unknown, wrong category, wrong types, NaN by name
    (DECIDE_S, {"applicants": [{"age": 30}]}, 422, ["body", "applicants", 0, "job"], "missing"),
    (DECIDE_S, {"applicants": [{"age": 30, "job": "admin", "colour": "red"}]}, 422,
     ["body", "applicants", 0, "colour"], "extra_forbidden"),
    (DECIDE_S, {"applicants": [{"age": 30, "job": "admin"}, {"age": 3, "job": "pilot"}]}, 422,
     ["body", "applicants", 1, "job"], "literal_error"),
    (DECIDE_S, {"applicants": [{"age": "30", "job": "admin"}]}, 422,
     ["body", "applicants", 0, "age"], "float_type"),
    (DECIDE_S, {"applicants": [{"age": 30, "job": 1}]}, 422, ["body", "applicants", 0, "job"],
     "literal_error"),
    (DECIDE_S, '{"applicants": [{"age": NaN, "job": "admin"}]}', 422,
     ["body", "applicants", 0, "age"], "finite_number"),
    (DECIDE_S, {"applicants": [[30.0, 1.0, 0.0]]}, 422, ["body", "applicants", 0], "model_type"),
    # unknown policy
    ("/v1/policies/nope/decide", {"applicants": [[1.0, 2.0, 3.0]]}, 404, ["path", "name"],
     "not_found"),
    # oversized body (max_body_bytes=4000)
    (DECIDE_P, {"applicants": [[1.0, 2.0, 3.0]], "pad": "x" * 5000}, 413, ["body"],
     "body_too_large"),
    # feedback: bad shapes
    ("/v1/feedback", {"outcomes": []}, 422, ["body", "outcomes"], "too_short"),
    ("/v1/feedback", {"outcomes": [{"decision_id": "{pending}", "repaid": "yes"}]}, 422,
     ["body", "outcomes", 0, "repaid"], "bool_type"),
    ("/v1/feedback", {"outcomes": [{"decision_id": "{pending}", "repaid": 1}]}, 422,
     ["body", "outcomes", 0, "repaid"], "bool_type"),
    ("/v1/feedback", {"outcomes": [{"decision_id": "{pending}", "repaid": True}] * 4}, 422,
     ["body", "outcomes"], "too_long"),
    # feedback: unknown, rejected, conflicting (each with a good item first: refused whole)
    ("/v1/feedback", {"outcomes": [{"decision_id": "{pending}", "repaid": True},
                                   {"decision_id": "f" * 32, "repaid": True}]}, 404,
     ["body", "outcomes", 1, "decision_id"], "not_found"),
    ("/v1/feedback", {"outcomes": [{"decision_id": "{pending}", "repaid": True},
                                   {"decision_id": "{rejected}", "repaid": False}]}, 409,
     ["body", "outcomes", 1, "decision_id"], "rejected_decision"),
    ("/v1/feedback", {"outcomes": [{"decision_id": "{pending}", "repaid": True},
                                   {"decision_id": "{repaid}", "repaid": False}]}, 409,
     ["body", "outcomes", 1, "repaid"], "conflicting_outcome"),
    ("/v1/feedback", {"outcomes": [{"decision_id": "{pending}", "repaid": True},
                                   {"decision_id": "{pending}", "repaid": False}]}, 409,
     ["body", "outcomes", 1, "repaid"], "conflicting_outcome"),
    ("/v1/policies/s/feedback", {"outcomes": [{"decision_id": "{pending}", "repaid": True}]}, 404,
     ["body", "outcomes", 0, "decision_id"], "not_found"),
    ("/v1/policies/nope/feedback", {"outcomes": [{"decision_id": "{pending}", "repaid": True}]},
     404, ["path", "name"], "not_found"),
    # policy creation
    ("/v1/policies", {"name": "p", "algorithm": "plot", "features": 3}, 409, ["body", "name"],
     "already_exists"),
    ("/v1/policies", {"name": "q", "algorithm": "magic", "features": 3}, 422,
     ["body", "algorithm"], "literal_error"),
    ("/v1/policies", {"name": "q", "algorithm": "plot", "features": 3, "params": {"colour": 1}},
     422, ["body", "params", "colour"], "unknown_parameter"),
    ("/v1/policies", {"name": "q", "algorithm": "plot", "features": 3, "params": {"steps": "5"}},
     422, ["body", "params", "steps"], "int_type"),
    ("/v1/policies", {"name": "q", "algorithm": "plot", "features": 3,
                      "params": {"epsilon": 2.0}}, 422, ["body", "params", "epsilon"],
     "out_of_range"),
    ("/v1/policies", {"name": "q", "algorithm": "plot", "features": 3,
                      "params": {"hidden": 10**9}}, 422, ["body", "params", "hidden"],
     "out_of_range"),
    ("/v1/policies", '{"name": "q", "algorithm": "plot", "features": 3, "params": {"lr": NaN}}',
     422, ["body", "params", "lr"], "finite_number"),
    ("/v1/policies", {"name": "q", "algorithm": "plot", "features": True}, 422,
     ["body", "features"], "int_type"),
    ("/v1/policies", {"name": "q", "algorithm": "plot", "features": 0}, 422,
     ["body", "features"], "greater_than_equal"),
    ("/v1/policies", {"name": "q", "algorithm": "plot", "features": 3, "schema": SCHEMA}, 422,
     ["body"], "value_error"),
    ("/v1/policies", {"name": "q", "algorithm": "plot"}, 422, ["body"], "value_error"),
    ("/v1/policies", {"name": "bad name!", "algorithm": "plot", "features": 3}, 422,
     ["body", "name"], "string_pattern_mismatch"),
    ("/v1/policies", {"name": "q", "algorithm": "plot", "features": 3, "max_exploratory": -1},
     422, ["body", "max_exploratory"], "greater_than_equal"),
    ("/v1/policies", {"name": "q", "algorithm": "plot", "features": 3,
                      "outcome_deadline_seconds": 0}, 422, ["body", "outcome_deadline_seconds"],
     "greater_than"),
    ("/v1/policies", {"name": "q", "algorithm": "plot", "features": 3,
                      "outcome_deadline_seconds": 1e300}, 422, ["body", "outcome_deadline_seconds"],
     "less_than_equal"),
    ("/v1/policies", {"name": "q", "algorithm": "plot", "features": 3,
                      "outcome_deadline_seconds": 5, "deadline_action": "forgive"}, 422,
     ["body", "deadline_action"], "literal_error"),
    ("/v1/policies", {"name": "q", "algorithm": "plot", "schema": {"fields": [
        {"name": "job", "type": "categorical"}]}}, 422, ["body", "schema", "fields", 0],
     "value_error"),
    ("/v1/policies", {"name": "q", "algorithm": "plot", "schema": {"fields": [
        {"name": "a", "type": "numeric"}, {"name": "a", "type": "numeric"}]}}, 422,
     ["body", "schema"], "value_error"),
    ("/v1/policies", {"name": "q", "algorithm": "plot", "features": 3, "featurs": 3}, 422,
     ["body", "featurs"], "extra_forbidden"),
    # integers beyond any database column (1e20 was a 500 on SQLite, a 503 on PostgreSQL)
    ("/v1/policies", {"name": "q", "algorithm": "plot", "features": 3,
                      "max_exploratory": 10**20}, 422, ["body", "max_exploratory"],
     "less_than_equal"),
    ("/v1/policies", {"name": "q", "algorithm": "plot", "features": 10**20}, 422,
     ["body", "features"], "less_than_equal"),
    # control characters and lone surrogates in any string (NUL was a 503 on PostgreSQL)
    ("/v1/policies", {"name": "q\u0000", "algorithm": "plot", "features": 3}, 422,
     ["body", "name"], "string_pattern_mismatch"),
    ("/v1/policies", {"name": "q", "algorithm": "plot", "schema": {"fields": [
        {"name": "a\u0000b", "type": "numeric"}]}}, 422,
     ["body", "schema", "fields", 0, "name"], "control_character"),
    ("/v1/policies", {"name": "q", "algorithm": "plot", "schema": {"fields": [
        {"name": "job", "type": "categorical", "categories": ["admin", "x\u001by"]}]}}, 422,
     ["body", "schema", "fields", 0, "categories", 1], "control_character"),
    ("/v1/policies", '{"name": "q", "algorithm": "plot", "schema": {"fields": ['
     '{"name": "\\ud800", "type": "numeric"}]}}', 422,
     ["body", "schema", "fields", 0, "name"], "string_unicode"),
    ("/v1/feedback", {"outcomes": [{"decision_id": "ab\u0000", "repaid": True}]}, 422,
     ["body", "outcomes", 0, "decision_id"], "control_character"),
    (DECIDE_S, {"applicants": [{"age": 30, "job": "admin\u0000"}]}, 422,
     ["body", "applicants", 0, "job"], "literal_error"),
    # the decide's idempotency key: 1-128 of [A-Za-z0-9._:-]
    (DECIDE_P, {"applicants": [[1.0, 2.0, 3.0]], "request_id": ""}, 422,
     ["body", "request_id"], "string_too_short"),
    (DECIDE_P, {"applicants": [[1.0, 2.0, 3.0]], "request_id": "x" * 129}, 422,
     ["body", "request_id"], "string_too_long"),
    (DECIDE_P, {"applicants": [[1.0, 2.0, 3.0]], "request_id": "a b"}, 422,
     ["body", "request_id"], "string_pattern_mismatch"),
    (DECIDE_P, {"applicants": [[1.0, 2.0, 3.0]], "request_id": "a\u0000"}, 422,
     ["body", "request_id"], "string_pattern_mismatch"),
    (DECIDE_P, {"applicants": [[1.0, 2.0, 3.0]], "request_id": 7}, 422,
     ["body", "request_id"], "string_type"),
]
# fmt: on


@pytest.mark.parametrize(
    ("path", "body", "status", "loc", "kind"),
    BAD_REQUESTS,
    ids=[f"{i}-{r[2]}-{r[4]}" for i, r in enumerate(BAD_REQUESTS)],
)
def test_bad_input_is_refused_and_changes_nothing(served, served_db, path, body, status, loc, kind):
    client, ids = served
    text = body if isinstance(body, str) else json.dumps(body)
    for key, decision_id in ids.items():
        text = text.replace("{" + key + "}", decision_id)
    before = db_dump(served_db)
    response = _raw(client, path, text)
    assert response.status_code == status, response.text
    detail = response.json()["detail"]
    assert isinstance(detail, list) and detail
    assert detail[0]["loc"] == loc
    assert detail[0]["type"] == kind
    assert set(detail[0]) == {"loc", "msg", "type"} and detail[0]["msg"]
    assert db_dump(served_db) == before


def test_streamed_oversized_body_is_413(served, served_db):
    client, _ = served
    before = db_dump(served_db)

    def chunks():  # no Content-Length: chunked transfer, counted as it streams in
        yield b'{"applicants": [[1.0, 2.0, 3.0]], "pad": "'
        for _ in range(10):
            yield b"x" * 1000
        yield b'"}'

    response = client.post(DECIDE_P, content=chunks(), headers={"content-type": "application/json"})
    assert response.status_code == 413
    assert response.json()["detail"][0]["loc"] == ["body"]
    assert db_dump(served_db) == before


def test_bad_requests_leave_the_model_as_a_twin_without_them(open_app, tmp_path):
    """Refused requests do not touch the live policy either: the next decisions are a twin's."""
    outs = []
    for twin, noisy in (("a.db", False), ("b.db", True)):
        with open_app(tmp_path / twin) as client:
            create_policy(client, params={"seed": 5})
            first = decide(client, [[1.0, 2.0, 3.0], [-1.0, -2.0, 0.0]])
            if noisy:
                bad = [{"applicants": [[1.0, float("nan"), 2.0]]}, {"applicants": [[1.0]]}]
                for body in bad:
                    assert _raw(client, DECIDE_P, json.dumps(body)).status_code == 422
                unknown = {
                    "outcomes": [
                        {"decision_id": first[0]["decision_id"], "repaid": True},
                        {"decision_id": "0" * 32, "repaid": True},
                    ]
                }
                assert client.post("/v1/feedback", json=unknown).status_code == 404
            feedback(client, [(first[0]["decision_id"], True), (first[1]["decision_id"], False)])
            outs.append(
                [
                    {k: v for k, v in d.items() if k != "decision_id"}
                    for d in decide(client, [[0.5, 0.5, 0.5], [-1.0, 0.0, 1.0]])
                ]
            )
    assert outs[0] == outs[1]


def test_a_well_formed_request_id_is_accepted(open_app):
    with open_app() as client:
        create_policy(client)
        body = {"applicants": [[1.0, 2.0, 3.0]], "request_id": "batch-2026.01.01:7_A"}
        response = client.post(DECIDE_P, json=body)
        assert response.status_code == 200, response.text


def test_nan_in_an_error_does_not_break_the_error_response(served):
    client, _ = served
    response = _raw(client, "/v1/feedback", '{"outcomes": [{"decision_id": NaN, "repaid": true}]}')
    assert response.status_code == 422
    assert response.json()["detail"][0]["loc"] == ["body", "outcomes", 0, "decision_id"]
