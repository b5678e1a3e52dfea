"""The lending controls over HTTP: hard rules, reasons, the exploration budget, outcomes by
group (non-input fields), shadow mode (docs/SERVICE.md, "Lending controls")."""

from __future__ import annotations

from typing import Any

import numpy as np
import pytest
from api_helpers import FAST, FAST_CLONE

SCHEMA = {
    "fields": [
        {"name": "age", "type": "numeric"},
        {"name": "income", "type": "numeric"},
        {"name": "job", "type": "categorical", "categories": ["a", "b", "c"]},
        {"name": "sex", "type": "categorical", "categories": ["f", "m"], "input": False},
    ]
}
RULES = [
    {"name": "adult", "field": "age", "op": ">=", "value": 25},
    {"name": "no-c", "field": "job", "op": "not_in", "value": ["c"]},
]


def applicant(rng: np.random.Generator) -> dict[str, Any]:
    return {
        "age": float(rng.integers(18, 70)),
        "income": float(np.round(rng.normal(3000, 1000), 1)),
        "job": str(rng.choice(["a", "b", "c"])),
        "sex": str(rng.choice(["f", "m"])),
    }


def repaid(x: dict[str, Any]) -> bool:
    return x["income"] > 2800 and x["job"] != "b"


def make(client, name: str = "p", **extra: Any) -> dict[str, Any]:
    body = {
        "name": name,
        "algorithm": "plot",
        "params": {**FAST, **FAST_CLONE, "epsilon": 0.5, "seed": 1},
        "schema": SCHEMA,
        **extra,
    }
    response = client.post("/v1/policies", json=body)
    assert response.status_code == 201, response.text
    return response.json()


def play(client, name: str, batches: int, rng: np.random.Generator, **extra: Any) -> list:
    """Decide ``batches`` batches of 16, feeding every granted loan's outcome back; returns
    (applicant, decision, batch index) for every applicant."""
    seen = []
    for b in range(batches):
        batch = [applicant(rng) for _ in range(16)]
        body: dict[str, Any] = {"applicants": batch}
        if "incumbent" in extra:
            body["incumbent"] = [extra["incumbent"](x) for x in batch]
        response = client.post(f"/v1/policies/{name}/decide", json=body)
        assert response.status_code == 200, response.text
        decided = response.json()["decisions"]
        seen += [(x, d, b) for x, d in zip(batch, decided, strict=True)]
        outcomes = [
            {"decision_id": d["decision_id"], "repaid": repaid(x)}
            for x, d in zip(batch, decided, strict=True)
            if d["accept"]
        ]
        if outcomes:
            assert client.post("/v1/feedback", json={"outcomes": outcomes}).status_code == 200
    return seen


def test_rules_are_never_broken(client):
    policy = make(client, rules=RULES)
    assert policy["rules"] == RULES and policy["features"] == 5  # sex is not an input
    seen = play(client, "p", 12, np.random.default_rng(0))
    failing = [(x, d) for x, d, _ in seen if x["age"] < 25 or x["job"] == "c"]
    assert failing and len(failing) < len(seen)
    for x, d in failing:
        assert not d["accept"] and not d["exploratory"] and not d["pseudo_labelled"]
        expected = "adult" if x["age"] < 25 else "no-c"
        assert d["rule"] == expected and d["reasons"] == [{"rule": expected}]
    for x, d, _ in seen:
        if x["age"] >= 25 and x["job"] != "c":
            assert d["rule"] is None
    audit = client.get(f"/v1/decisions/{failing[0][1]['decision_id']}").json()
    assert audit["rule"] == failing[0][1]["rule"] and audit["reasons"] == failing[0][1]["reasons"]
    assert sum(d["accept"] for _, d, _ in seen) > 0  # the others are lent to


def test_a_vector_policy_rule_names_a_feature(client):
    rule = {"name": "x0", "feature": 0, "op": ">", "value": 0.0}
    body = {"name": "v", "algorithm": "greedy", "features": 2, "params": FAST, "rules": [rule]}
    assert client.post("/v1/policies", json=body).status_code == 201
    decided = client.post(
        "/v1/policies/v/decide", json={"applicants": [[-1.0, 5.0], [1.0, 5.0]]}
    ).json()["decisions"]
    assert [d["accept"] for d in decided] == [False, True]  # the cold start accepts the other
    assert decided[0]["rule"] == "x0"


@pytest.mark.parametrize(
    ("rule", "loc"),
    [
        ({"name": "r", "field": "height", "op": ">", "value": 1}, ["body", "rules", 0, "field"]),
        ({"name": "r", "field": "age", "op": ">", "value": "old"}, ["body", "rules", 0, "value"]),
        ({"name": "r", "field": "job", "op": ">", "value": "a"}, ["body", "rules", 0, "op"]),
        ({"name": "r", "field": "job", "op": "==", "value": "z"}, ["body", "rules", 0, "value"]),
        ({"name": "r", "field": "job", "op": "in", "value": "a"}, ["body", "rules", 0, "value"]),
        ({"name": "r", "feature": 1, "op": "==", "value": 1}, ["body", "rules", 0, "field"]),
    ],
)
def test_bad_rules_are_refused_naming_the_key(client, rule, loc):
    response = client.post(
        "/v1/policies",
        json={"name": "p", "algorithm": "plot", "schema": SCHEMA, "rules": [rule]},
    )
    assert response.status_code == 422, response.text
    assert response.json()["detail"][0]["loc"] == loc
    assert client.get("/v1/policies/p").status_code == 404  # nothing stored


@pytest.mark.parametrize(
    ("extra", "loc"),
    [
        ({"rules": [{"name": "r", "field": "age", "op": "~", "value": 1}]}, "rules"),
        ({"exploration_budget": {"max_accepts": -1}}, "exploration_budget"),
        ({"exploration_budget": {"window_batches": 0}}, "exploration_budget"),
        ({"exploration_budget": {"max_expected_loss": "a lot"}}, "exploration_budget"),
        ({"mode": "dark"}, "mode"),
    ],
)
def test_bad_controls_are_refused(client, extra, loc):
    response = client.post(
        "/v1/policies", json={"name": "p", "algorithm": "plot", "schema": SCHEMA, **extra}
    )
    assert response.status_code == 422, response.text
    assert response.json()["detail"][0]["loc"][:2] == ["body", loc]
    assert client.get("/v1/policies/p").status_code == 404


def test_a_rejections_top_reason_points_the_way(client):
    """Moving the top reason's field to the reference raises the base score by -effect."""
    make(client)
    seen = play(client, "p", 10, np.random.default_rng(3))
    live = client.app.state.engine.live.get("p")  # type: ignore[attr-defined]
    record = client.get("/v1/policies/p").json()
    means = {f["name"]: f.get("mean") for f in record["schema"]["fields"]}
    checked = 0
    for x, d, b in seen:
        if b < 9 or d["accept"] or not d["reasons"]:
            continue
        top = d["reasons"][0]
        assert top["effect"] < 0
        assert [r["effect"] for r in d["reasons"]] == sorted(r["effect"] for r in d["reasons"])
        if means.get(top["field"]) is None:
            continue  # a categorical field: its reference is the mode
        moved = {**x, top["field"]: means[top["field"]]}
        before, after = live.policy.base_logits(live.encoder.encode([x, moved]).X)
        assert after - before == pytest.approx(-top["effect"], abs=1e-5)
        checked += 1
    assert checked > 0


def test_exploration_spend_never_exceeds_the_budget(client):
    budget = {"max_accepts": 3, "max_expected_loss": 1.2, "window_batches": 4}
    make(client, exploration_budget=budget)
    seen = play(client, "p", 14, np.random.default_rng(5))
    per_batch: dict[int, list[float]] = {}
    for _, d, b in seen:
        per_batch.setdefault(b, [])
        if d["accept"] and d["exploratory"]:
            per_batch[b].append(1 - d["p_base"])
    assert len(per_batch[0]) == 2  # the cold start counts: two at 0.5 fit in 1.2
    for end in range(14):
        window = [loss for b in range(max(0, end - 3), end + 1) for loss in per_batch[b]]
        assert len(window) <= 3 and sum(window) <= 1.2 + 1e-9
    assert sum(len(v) for v in per_batch.values()) > 2  # it does explore later
    exploration = client.get("/v1/policies/p").json()["exploration"]
    last = [loss for b in range(10, 14) for loss in per_batch[b]]
    assert exploration["spent_accepts"] == len(last)
    assert exploration["spent_expected_loss"] == pytest.approx(sum(last))
    assert exploration["window_batches"] == 4


def test_outcomes_by_group_equal_the_audit(client):
    make(client, rules=RULES)
    seen = play(client, "p", 8, np.random.default_rng(7))
    response = client.get("/v1/policies/p/groups", params={"field": "sex"})
    assert response.status_code == 200, response.text
    table = {g["value"]: g for g in response.json()["groups"]}
    for sex in ("f", "m"):
        mine = [(x, d) for x, d, _ in seen if x["sex"] == sex]
        granted = [(x, d) for x, d in mine if d["accept"]]
        group = table[sex]
        assert group["decisions"] == len(mine)
        assert group["accepted"] == len(granted) == group["outcomes"]
        assert group["repaid"] == sum(repaid(x) for x, _ in granted)
        assert group["exploratory_accepts"] == sum(d["exploratory"] for _, d in granted)
    rates = [g["accept_rate"] for g in table.values()]
    for g in table.values():
        assert g["accept_rate_ratio"] == pytest.approx(g["accept_rate"] / max(rates))
        assert g["below_four_fifths"] == (g["accept_rate_ratio"] < 0.8)
    ages = client.get("/v1/policies/p/groups", params={"field": "age", "edges": "25,40"}).json()
    by_bucket = {g["value"]: g for g in ages["groups"]}
    assert by_bucket["[-inf, 25)"]["accepted"] == 0  # the rule
    assert sum(g["decisions"] for g in ages["groups"]) == len(seen)
    page = client.get("/v1/policies/p/groups", params={"field": "job", "limit": 2}).json()
    assert len(page["groups"]) == 2 and page["next"] == 2
    for params, loc in [
        ({"field": "height"}, ["query", "field"]),
        ({"field": "age", "edges": "40,25"}, ["query", "edges"]),
        ({"field": "sex", "edges": "1"}, ["query", "edges"]),
    ]:
        bad = client.get("/v1/policies/p/groups", params=params)
        assert bad.status_code == 422 and bad.json()["detail"][0]["loc"] == loc


def test_shadow_mode_lends_as_the_incumbent_then_goes_live(client):
    def incumbent(x: dict[str, Any]) -> bool:
        return x["income"] > 3000

    make(client, mode="shadow")
    seen = play(client, "p", 8, np.random.default_rng(9), incumbent=incumbent)
    for x, d, _ in seen:
        assert d["accept"] == incumbent(x) and not d["exploratory"]
        assert isinstance(d["policy_accept"], bool)
    policy = client.get("/v1/policies/p").json()
    shadow = policy["shadow"]
    assert policy["mode"] == "shadow" and shadow["decisions"] == len(seen)
    agreed = sum(d["policy_accept"] == d["accept"] for _, d, _ in seen)
    assert shadow["agreement"] == pytest.approx(agreed / len(seen))
    would = [(x, d) for x, d, _ in seen if d["accept"] and d["policy_accept"]]
    assert shadow["would_accept_outcomes"] == len(would)
    if would:
        rate = sum(repaid(x) for x, _ in would) / len(would)
        assert shadow["would_accept_repay_rate"] == pytest.approx(rate)
    assert policy["stats"]["outcomes"] == sum(incumbent(x) for x, _, _ in seen)
    assert policy["stats"]["model_version"] > 0  # it learnt from the incumbent's loans
    # the incumbent is required in shadow mode, and only there
    rng = np.random.default_rng(10)
    for body in (
        {"applicants": [applicant(rng)]},
        {"applicants": [applicant(rng)], "incumbent": [True, False]},
    ):
        bad = client.post("/v1/policies/p/decide", json=body)
        assert bad.status_code == 422 and bad.json()["detail"][0]["loc"] == ["body", "incumbent"]
    # a retry with its request_id must carry the same incumbent decisions
    once = {"applicants": [applicant(rng), applicant(rng)], "request_id": "shadow-1"}
    first = client.post("/v1/policies/p/decide", json={**once, "incumbent": [True, False]})
    assert first.status_code == 200
    retried = client.post("/v1/policies/p/decide", json={**once, "incumbent": [True, False]})
    assert retried.json() == first.json()
    other = client.post("/v1/policies/p/decide", json={**once, "incumbent": [False, False]})
    assert other.status_code == 409 and other.json()["detail"][0]["loc"] == ["body", "incumbent"]
    switched = client.patch("/v1/policies/p", json={"mode": "live"})
    assert switched.status_code == 200 and switched.json()["mode"] == "live"
    decided = client.post("/v1/policies/p/decide", json={"applicants": [applicant(rng)]})
    assert decided.status_code == 200 and decided.json()["decisions"][0]["policy_accept"] is None
    bad = client.post(
        "/v1/policies/p/decide", json={"applicants": [applicant(rng)], "incumbent": [True]}
    )
    assert bad.status_code == 422
    assert client.patch("/v1/policies/p", json={"mode": "dark"}).status_code == 422
    assert client.patch("/v1/policies/nope", json={"mode": "live"}).status_code == 404
