"""Requests that used to hurt the server: costly or broken policies, database errors, bodies.

Each test names the finding of issue 9 it answers; all talk HTTP to the real app.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from api_helpers import FAST, applicants, decide, feedback, label

from service.core.errors import InvalidInput
from service.params import PARAM_CHOICES, PARAM_DOMAINS, Interval
from service.policies import POLICIES, hyper_parameter_names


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
        for name in hyper_parameter_names(algorithm):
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


def _extremes(domain: Interval) -> list[float]:
    low = math.nextafter(domain.low, math.inf) if domain.open_low else domain.low
    high = math.nextafter(domain.high, -math.inf) if domain.open_high else domain.high
    return [low, high]


# Parameters that only act in a mode of the policy: tried in that mode.
_MODE = {"tau": {"weight_schedule": "theorem"}, "delta": {"weight_schedule": "theorem"}}
_MODE["gamma"] = {"coin": "gap"}
_INTEGER = {"hidden", "batch_size", "steps", "clone_steps", "horizon", "seed"}


def test_every_accepted_extreme_value_decides(client):
    """Each parameter at both ends of its domain: refused as too costly, or a policy that
    trains, decides and learns with finite probabilities (never a 5xx)."""
    rng = np.random.default_rng(0)
    n = 0
    for algorithm in POLICIES:
        allowed = hyper_parameter_names(algorithm)
        for name in allowed:
            if name not in PARAM_DOMAINS:
                continue
            mode = {k: v for k, v in _MODE.get(name, {}).items() if k in allowed}
            for value in _extremes(PARAM_DOMAINS[name]):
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

