"""Requests that used to hurt the server: costly or broken policies, database errors, bodies.

Each test names the finding of issue 9 it answers; all talk HTTP to the real app.
"""

from __future__ import annotations

import logging
import math
import os
import sqlite3
import threading
import time
import typing
from pathlib import Path

import httpx
import numpy as np
import pytest
from api_helpers import FAST, applicants, create_policy, decide, feedback, label

from service.core.errors import InvalidInput
from service.params import PARAM_CHOICES, PARAM_DOMAINS, Interval, domain_of
from service.policies import POLICIES, hyper_parameter_names
from simulator.server import spawn_server

REPO = Path(__file__).resolve().parents[2]


def _create(client, algorithm, params, features=3):
    body = {"name": "h", "algorithm": algorithm, "features": features, "params": params}
    return client.post("/v1/policies", json=body)


def _locs(response):
    return [tuple(d["loc"]) for d in response.json()["detail"]]


# -- the cost bound ------------------------------------------------------------------------------
def test_a_policy_that_would_train_for_hours_is_refused_naming_its_parameters(client):
    # issue 9: hidden 4096, features 4096, steps up to 100000: hours per decide, 67 MB checkpoints
    response = _create(
        client, "plot", {"hidden": 4096, "steps": 100_000, "clone_steps": 100_000}, 4096
    )
    assert response.status_code == 422, response.text
    locs = _locs(response)
    for name in ("steps", "clone_steps", "hidden", "batch_size"):
        assert ("body", "params", name) in locs
    assert {d["type"] for d in response.json()["detail"]} == {"too_costly"}
    # only what counts for this spec is named: no members without the bootstrap coin, no L2
    # candidates at one (lowering either would change nothing)
    for inert in ("bootstrap_members", "l2_candidates"):
        assert ("body", "params", inert) not in locs
    members = {"hidden": 4096, "steps": 100_000, "coin": "bootstrap", "l2_candidates": 2}
    locs = _locs(_create(client, "plot", {**members, "weight_decay": 1e-4}, 4096))
    assert ("body", "params", "bootstrap_members") in locs
    assert ("body", "params", "l2_candidates") in locs
    # many tiny steps cost too: a step has a fixed cost whatever the network's size
    response = _create(client, "greedy", {"hidden": 1, "steps": 100_000, "batch_size": 1}, 1)
    assert response.status_code == 422, response.text
    assert ("body", "params", "steps") in _locs(response)


def test_a_checkpoint_too_large_is_refused(client):
    # Neural-LinUCB's design is (hidden + 1)^2 float64s whatever the features: 134 MB at 4096
    response = _create(client, "neural_linucb", {"hidden": 4096, "steps": 1})
    assert response.status_code == 422, response.text
    assert _locs(response) == [("body", "params", "hidden")]
    assert "max_checkpoint_params" in response.json()["detail"][0]["msg"]
    # and PLOT's leverage count keeps the same design: at hidden 512 its 263,169 numbers
    # and two 8-feature networks fit, and at 1024 the design alone (1,050,625) does not
    leverage = {"margin_count": "leverage", "steps": 1, "clone_steps": 1}
    response = _create(client, "plot", {**leverage, "hidden": 1024}, 8)
    assert response.status_code == 422, response.text
    assert _locs(response) == [("body", "params", "hidden")]
    assert _create(client, "plot", {**leverage, "hidden": 512}, 8).status_code == 201


def test_the_cost_bounds_are_settings(open_app, monkeypatch):
    monkeypatch.setenv("PLOT_MAX_TRAINING_WORK", "1e8")  # the default PLOT on 8 features: 2e8
    monkeypatch.setenv("PLOT_MAX_CHECKPOINT_PARAMS", "100")
    with open_app() as client:
        response = _create(client, "plot", {}, 8)
        assert response.status_code == 422, response.text
        assert ("body", "params", "clone_steps") in _locs(response)
        assert ("body", "params", "hidden") in _locs(response)  # 8*40 + 81 numbers > 100
        assert _create(client, "greedy", {"hidden": 4, "steps": 10}, 8).status_code == 201


def test_the_defaults_admit_the_policies_of_the_docs(client):
    # PLOT's default and the authors' budget on the widest inputs the API takes
    assert _create(client, "plot", {}, 4096).status_code == 201
    response = client.post(
        "/v1/policies", json={"name": "paper", "algorithm": "plot_paper", "features": 4096}
    )
    assert response.status_code == 201, response.text


# -- every hyper-parameter's domain -------------------------------------------------------------
def test_every_hyper_parameter_of_every_policy_has_a_domain():
    typed = {"seed"}  # an int like the others, listed to make the point that none is left out
    for algorithm in POLICIES:
        hints = typing.get_type_hints(POLICIES[algorithm].__init__)
        for name in hyper_parameter_names(algorithm):
            if hints.get(name) is bool:  # its type is its domain: strict JSON true or false
                continue
            assert name in PARAM_DOMAINS or name in PARAM_CHOICES or name in typed, (
                f"{algorithm}.{name} has no domain in service.params"
            )


# Values accepted at creation that broke every later decide on main (issue 9), and more of the
# same kind: each must now be a 422 naming the parameter.
# fmt: off
BROKEN = [
    ("plot", {"weight_schedule": "theorem", "delta": 0.0}, "delta"),
    ("plot", {"weight_schedule": "theorem", "delta": -1.0}, "delta"),
    ("plot", {"weight_schedule": "theorem", "delta": 100.0}, "delta"),
    ("plot", {"weight_schedule": "theorem", "delta": 1e-300}, "delta"),
    ("plot", {"weight_schedule": "theorem", "tau": -1000.0}, "tau"),
    ("plot", {"weight": 1e308}, "weight"),
    ("plot", {"lr": 1e308}, "lr"),
    ("greedy", {"lr": 1e308}, "lr"),
    ("greedy", {"weight_decay": 1e300}, "weight_decay"),
    ("neuralucb", {"lam": 1e-300}, "lam"),
    ("neuralucb", {"nu": 1e308}, "nu"),
    ("neural_linucb", {"lam": 0.0}, "lam"),
    ("neural_linucb", {"alpha": 1e308}, "alpha"),
    ("egreedy", {"horizon": 10**30}, "horizon"),
    ("egreedy", {"schedule": "cubic"}, "schedule"),
    ("plot", {"decide_with": "nobody"}, "decide_with"),
    ("plot", {"screen_must_reject": "no"}, "screen_must_reject"),
    ("plot", {"screen_must_reject": 0}, "screen_must_reject"),
    ("plot", {"margin_laplace": "yes"}, "margin_laplace"),
    ("plot", {"margin_laplace": 1}, "margin_laplace"),
    ("plot", {"margin_count": "neighbours"}, "margin_count"),
    ("plot", {"margin_count": "leverage", "margin_laplace": False}, "margin_count"),
    ("plot", {"margin_count": "leverage", "margin": None}, "margin_count"),
    ("plot", {"margin_novelty": "yes"}, "margin_novelty"),
    ("plot", {"margin_novelty": 1}, "margin_novelty"),
    ("plot", {"margin_novelty": True, "margin_laplace": False}, "margin_novelty"),
    ("plot", {"margin_novelty": True, "margin": None}, "margin_novelty"),
    ("plot", {"margin_recurrence": "yes"}, "margin_recurrence"),
    ("plot", {"margin_recurrence": True, "margin": None}, "margin_recurrence"),
    ("plot", {"margin_rejected": "wide"}, "margin_rejected"),
    ("plot", {"margin_rejected": -4}, "margin_rejected"),
    ("plot", {"margin_rejected": 1e7}, "margin_rejected"),
    ("plot", {"margin_rejected": 4, "margin_laplace": False}, "margin_rejected"),
    ("plot", {"margin_after": -1}, "margin_after"),
    ("plot", {"margin_after": 2.5}, "margin_after"),
    ("greedy", {"optimizer": "sgd"}, "optimizer"),
    ("plot", {"seed": -1}, "seed"),
    ("plot", {"seed": 2**64}, "seed"),
]
# fmt: on


@pytest.mark.parametrize(("algorithm", "params", "name"), BROKEN)
def test_a_parameter_that_would_break_decide_is_refused_naming_it(client, algorithm, params, name):
    response = _create(client, algorithm, {**FAST, **params})
    assert response.status_code == 422, response.text
    assert _locs(response)[0] == ("body", "params", name)
    assert client.get("/v1/policies/h").status_code == 404


def test_a_decoupled_decay_that_would_flip_the_weights_is_refused_naming_what_was_set(client):
    # AdamW shrinks by (1 - lr lambda) each step: past 1 the weights change sign and blow up
    response = _create(client, "plot", {"optimizer": "adamw", "lr": 0.5, "weight_decay": 3.0})
    assert response.status_code == 422, response.text
    # the rule's parameters that the request set (not prior, left at its default)
    assert _locs(response) == [
        ("body", "params", "lr"),
        ("body", "params", "weight_decay"),
        ("body", "params", "optimizer"),
    ]
    assert "adamw" in response.json()["detail"][0]["msg"]
    assert client.get("/v1/policies/h").status_code == 404
    # PLOT's default is AdamW: lr alone can break the rule, and is then the one named
    response = _create(client, "plot", {"lr": 0.5, "weight_decay": 3.0, "prior": 0.0})
    assert _locs(response)[0] == ("body", "params", "lr")
    # the clone's own decay breaks it: the clone's parameter is named, not the base model's
    response = _create(client, "plot", {"lr": 0.5, "weight_decay": 2.0, "clone_weight_decay": 3.0})
    assert _locs(response) == [("body", "params", "lr"), ("body", "params", "clone_weight_decay")]
    assert client.get("/v1/policies/h").status_code == 404
    good = {"optimizer": "adamw", "lr": 0.5, "weight_decay": 2.0}
    assert _create(client, "plot", good).status_code == 201


@pytest.mark.parametrize(
    ("params", "names"),
    [
        # inside its domain [1, 7], but at the default decay 0.1 the ladder would top at 100
        ({"l2_candidates": 5}, ["l2_candidates"]),
        ({"l2_candidates": 2, "weight_decay": 0.0}, ["l2_candidates", "weight_decay"]),
    ],
)
def test_a_rule_across_parameters_names_the_ones_set(client, params, names):
    response = _create(client, "plot", {**FAST, **params})
    assert response.status_code == 422, response.text
    assert _locs(response) == [("body", "params", name) for name in names]
    assert {d["type"] for d in response.json()["detail"]} == {"invalid_parameters"}
    assert client.get("/v1/policies/h").status_code == 404


def _extremes(domain: Interval) -> list[float]:
    low = math.nextafter(domain.low, math.inf) if domain.open_low else domain.low
    high = math.nextafter(domain.high, -math.inf) if domain.open_high else domain.high
    return [low, high]


# Parameters that only act in a mode of the policy: tried in that mode.
_MODE = {"tau": {"weight_schedule": "theorem"}, "delta": {"weight_schedule": "theorem"}}
_MODE["gamma"] = {"coin": "gap"}
_MODE["bootstrap_members"] = _MODE["bootstrap_prior"] = {"coin": "bootstrap"}
# PLOT's default AdamW refuses lr x (decay + prior) > 1 (its own test above), so the prior's
# extremes are tried under Adam's L2, which takes them
_MODE["prior"] = {"optimizer": "adam"}
# the L2 ladder tops at weight_decay x 10^(K-2) <= 10: its domain's K = 7 is for a decay of 1e-4
# (PLOT refuses K = 7 at its default 0.1, a 422 naming l2_candidates: tested above)
_MODE["l2_candidates"] = {"weight_decay": 1e-4}
# the window before the margin applies, tried with the leverage count (a design in the state)
_MODE["margin_after"] = {"margin_count": "leverage"}
_INTEGER = {
    "hidden",
    "batch_size",
    "steps",
    "clone_steps",
    "pseudo_draws",
    "margin_after",
    "horizon",
    "seed",
}


def test_every_accepted_extreme_value_decides(client):
    """Each parameter at both ends of its domain: refused as too costly, or a policy that
    trains, decides and learns with finite probabilities (never a 5xx)."""
    rng = np.random.default_rng(0)
    n = 0
    for algorithm in POLICIES:
        allowed = hyper_parameter_names(algorithm)
        for name in allowed:
            domain = domain_of(algorithm, name)
            if domain is None:
                continue
            mode = {k: v for k, v in _MODE.get(name, {}).items() if k in allowed}
            for value in _extremes(domain):
                value = int(value) if name in _INTEGER else value
                params = {**FAST, "steps": 3, **mode, name: value}
                if "epsilon" in allowed and name != "epsilon":
                    params["epsilon"] = 1.0  # pseudo-label every reject: the clone trains
                n += 1
                policy = f"x{n}"
                body = {"name": policy, "algorithm": algorithm, "features": 3, "params": params}
                response = client.post("/v1/policies", json=body)
                if response.status_code == 422:
                    assert {d["type"] for d in response.json()["detail"]} == {"too_costly"}, (
                        algorithm,
                        name,
                        value,
                        response.text,
                    )
                    continue
                assert response.status_code == 201, (algorithm, name, value, response.text)
                for _ in range(3):
                    batch = applicants(rng, 6)
                    decisions = decide(client, batch, policy)
                    for d in decisions:
                        assert math.isfinite(d["p_base"]) and math.isfinite(d["p_decide"])
                    outcomes = [
                        (d["decision_id"], label(x))
                        for d, x in zip(decisions, batch, strict=True)
                        if d["accept"]
                    ]
                    if outcomes:
                        feedback(client, outcomes)
    assert n > 100


def test_a_costly_default_policy_fails_start_up_not_every_decide(open_app, monkeypatch):
    monkeypatch.setenv("PLOT_MAX_TRAINING_WORK", "1e6")
    default = '{"name": "d", "algorithm": "plot", "features": 8}'
    with pytest.raises(InvalidInput, match="training work"), open_app(default_policy=default):
        pass


# -- database errors -----------------------------------------------------------------------------
def _trigger(db_path, body: str | None) -> None:
    with sqlite3.connect(db_path) as connection:
        if body is None:
            connection.execute("DROP TRIGGER IF EXISTS hurt")
        else:
            connection.execute(f"CREATE TRIGGER hurt BEFORE INSERT ON decisions BEGIN {body}; END")


@pytest.mark.parametrize(
    ("body", "status", "kind"),
    [
        # the database cannot carry the write out: an outage, monitors count it, clients retry
        ("INSERT INTO disk_on_fire VALUES (1)", 503, "database_error"),
        # a constraint the request broke: the client's, not an outage
        ("SELECT RAISE(ABORT, 'constraint')", 409, "conflict"),
    ],
)
def test_database_errors_are_503_only_when_the_database_fails(
    open_app, db_path, caplog, body, status, kind
):
    secret = 12345.678  # an applicant value: must not reach the logs
    with open_app() as client:
        create_policy(client, features=2)
        _trigger(db_path, body)
        caplog.clear()
        with caplog.at_level(logging.INFO):
            response = client.post("/v1/policies/p/decide", json={"applicants": [[secret, 1.5]]})
        _trigger(db_path, None)
        assert response.status_code == status, response.text
        assert response.json()["detail"][0]["type"] == kind
        errors = [r for r in caplog.records if r.name == "service.errors"]
        assert len(errors) == 1 and "\n" not in errors[0].getMessage()
        for record in caplog.records:
            text = record.getMessage() + str(record.exc_text or "")
            assert str(secret) not in text and "[parameters" not in text, text
        assert decide(client, [[1.0, 2.0]])[0]["accept"]  # and the policy still serves


# -- bodies: the key first, every malformed body the one 422 -----------------------------------
MALFORMED = [
    (b'{"applicants": [[1.0, 2.0, \xff]]}', "invalid UTF-8"),
    (b'{"applicants": ' + b"[" * 100_000 + b"]" * 100_000 + b"}", "nesting"),
    (b'{"applicants": [[' + b"9" * 5000 + b", 1.0, 2.0]]}", "5000 digits"),
    (b'{"applicants": [[1.0, 2.0, 3.0]]', "broken JSON"),
]


@pytest.mark.parametrize("body", [m[0] for m in MALFORMED], ids=[m[1] for m in MALFORMED])
def test_every_malformed_body_is_the_documented_422(open_app, body):
    with open_app(api_key="k") as client:
        created = client.post(
            "/v1/policies",
            json={"name": "p", "algorithm": "greedy", "features": 3, "params": FAST},
            headers={"Authorization": "Bearer k"},
        )
        assert created.status_code == 201
        headers = {"content-type": "application/json"}
        # without the key: 401 whatever the body (it is not even read)
        response = client.post("/v1/policies/p/decide", content=body, headers=headers)
        assert response.status_code == 401, response.text
        assert response.headers["www-authenticate"] == "Bearer"
        assert response.json()["detail"][0]["loc"] == ["header", "authorization"]
        response = client.post(
            "/v1/policies/p/decide", content=body, headers={**headers, "Authorization": "Bearer k"}
        )
        assert response.status_code == 422, response.text
        (problem,) = response.json()["detail"]
        assert problem["type"] == "json_invalid" and problem["loc"][0] == "body"
        assert set(problem) == {"loc", "msg", "type"}


def test_the_key_is_checked_before_the_size(open_app):
    with open_app(api_key="k", max_body_bytes=100) as client:
        body = {"applicants": [[1.0, 2.0, 3.0]] * 50}
        assert client.post("/v1/policies/p/decide", json=body).status_code == 401
        response = client.post(
            "/v1/policies/p/decide", json=body, headers={"Authorization": "Bearer k"}
        )
        assert response.status_code == 413
        # the probes and the docs stay open
        assert client.get("/healthz").status_code == 200
        assert client.get("/openapi.json").status_code == 200


def test_a_large_body_without_the_key_is_not_parsed(tmp_path):
    """An 8 MB decide body (far more applicants than max_batch) without the key is a 401 before
    it is parsed: on main it was parsed and validated on the event loop first (0.75 s here,
    /healthz stalled as long). With the key it still is: that stall is bounded by the body size
    (printed; see RequestGate)."""
    rows = b",".join([b"[0.123456, 1.234567, -2.345678]"] * 260_000)
    big = b'{"applicants": [' + rows + b"]}"
    assert len(big) < 8 * 1024 * 1024
    with spawn_server(
        f"sqlite:///{tmp_path / 'plot.db'}",
        [
            "--api-key",
            "k",
            "--default-policy",
            '{"name": "p", "algorithm": "greedy", "features": 3}',
        ],
        env={**os.environ, "PYTHONPATH": str(REPO)},
        cwd=REPO,
        log_path=tmp_path / "server.log",
    ) as server:
        headers = {"content-type": "application/json"}

        def stall(key: str | None) -> tuple[int, float, float]:
            """(status, seconds of the big request, worst /healthz seconds meanwhile)"""
            done = threading.Event()
            answer: list[tuple[int, float]] = []

            def post_big() -> None:
                auth = {} if key is None else {"Authorization": f"Bearer {key}"}
                with httpx.Client(base_url=server.url, timeout=60) as http:
                    started = time.perf_counter()
                    status = http.post("/decide", content=big, headers={**headers, **auth})
                    answer.append((status.status_code, time.perf_counter() - started))
                done.set()

            worst = 0.0
            with httpx.Client(base_url=server.url, timeout=10) as http:
                thread = threading.Thread(target=post_big)
                thread.start()
                while not done.is_set():
                    started = time.perf_counter()
                    assert http.get("/healthz").status_code == 200
                    worst = max(worst, time.perf_counter() - started)
                    time.sleep(0.005)
                thread.join()
            return answer[0][0], answer[0][1], worst

        status, seconds, worst = stall(None)
        print(
            f"8 MB body without the key: {status} in {1000 * seconds:.0f} ms, worst /healthz "
            f"{1000 * worst:.0f} ms"
        )
        assert status == 401
        assert worst < 0.3  # reading 8 MB, not parsing it
        status, seconds, worst = stall("k")
        print(
            f"8 MB body with the key: {status} in {1000 * seconds:.0f} ms, worst /healthz "
            f"{1000 * worst:.0f} ms"
        )
        assert status == 422


def test_training_that_diverges_is_refused_and_stores_nothing(client):
    """Inputs at float32's edge pass validation but overflow the network: the decide that
    trains on them is a 409 policy_diverged, not a 5xx, and stores nothing."""
    huge = [[3e38, 3e38, -3e38]] * 4
    assert client.post("/v1/policies", json={"name": "p", "algorithm": "greedy", "features": 3,
                       "params": {"steps": 5, "hidden": 8}}).status_code == 201  # fmt: skip
    decided = client.post("/v1/policies/p/decide", json={"applicants": huge}).json()["decisions"]
    outcomes = [{"decision_id": d["decision_id"], "repaid": i % 2 == 0}
                for i, d in enumerate(decided)]  # fmt: skip
    assert client.post("/v1/feedback", json={"outcomes": outcomes}).status_code == 200
    response = client.post("/v1/policies/p/decide", json={"applicants": huge})
    assert response.status_code == 409, response.text
    assert response.json()["detail"][0]["type"] == "policy_diverged"
    assert client.get("/v1/policies/p").json()["stats"]["decisions"] == 4
