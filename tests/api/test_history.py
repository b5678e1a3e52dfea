"""POST /v1/policies/{name}/history: a lender's loan book, over HTTP, on real SQLite files."""

from __future__ import annotations

import numpy as np
import pytest
from api_helpers import applicants, create_policy, db_dump, decide, feedback, label, table_counts

RETURNED = ("accept", "p_base", "p_decide", "exploratory", "pseudo_labelled", "model_version")
SCHEMA = {
    "fields": [
        {"name": "age", "type": "numeric"},
        {"name": "job", "type": "categorical", "categories": ["admin", "services"]},
    ]
}


def loan_book(seed: int, n: int) -> list[dict]:
    rows = applicants(np.random.default_rng(seed), n)
    return [{"applicant": x, "repaid": label(x)} for x in rows]


def import_history(client, loans, name: str = "p") -> dict:
    response = client.post(f"/v1/policies/{name}/history", json={"loans": loans})
    assert response.status_code == 200, response.text
    return response.json()


def stats(client, name: str = "p") -> dict:
    return client.get(f"/v1/policies/{name}").json()["stats"]


@pytest.mark.parametrize("algorithm", ["plot", "greedy", "neuralucb"])
def test_a_policy_with_a_loan_book_does_not_cold_start(client, algorithm):
    create_policy(client, algorithm=algorithm, params={"seed": 2})
    loans = loan_book(0, 60)
    assert import_history(client, loans) == {"imported": 60, "history": 60}
    repaid = sum(loan["repaid"] for loan in loans)
    assert 0 < repaid < 60
    after_import = stats(client)
    assert after_import["history"] == 60 and after_import["history_repaid"] == repaid
    # not decisions, not outcomes, not reward
    assert after_import["decisions"] == after_import["outcomes"] == after_import["reward"] == 0

    batch = applicants(np.random.default_rng(1), 16)
    decisions = decide(client, batch)
    # a cold start accepts all at p = 0.5 and model version 0; this one trained on the book
    assert all(d["model_version"] == 1 for d in decisions)
    assert len({d["p_base"] for d in decisions}) > 1
    assert not all(d["accept"] and d["exploratory"] for d in decisions)
    # the base model learnt the book's rule: it ranks repayers above defaulters
    p_repaid = [d["p_base"] for d, x in zip(decisions, batch, strict=True) if label(x)]
    p_default = [d["p_base"] for d, x in zip(decisions, batch, strict=True) if not label(x)]
    assert np.mean(p_repaid) > np.mean(p_default)
    accepted = sum(d["accept"] for d in decisions)
    assert stats(client) == {
        **after_import,
        "decisions": 16,
        "accepted": accepted,
        "exploratory": sum(d["exploratory"] for d in decisions),
        "pending": accepted,
        "model_version": 1,
    }


def test_with_no_exploration_budget_only_a_loan_book_lets_a_policy_lend(client):
    for name in ("cold", "book"):
        create_policy(client, name, algorithm="greedy", max_exploratory=0, params={"seed": 1})
    import_history(client, loan_book(0, 80), "book")
    batch = applicants(np.random.default_rng(3), 32)
    assert not any(d["accept"] for d in decide(client, batch, "cold"))
    assert any(d["accept"] for d in decide(client, batch, "book"))


def test_a_schema_policy_freezes_its_statistics_from_the_book(client):
    create_policy(client, features=None, schema=SCHEMA)
    loans = [
        {"applicant": {"age": age, "job": job}, "repaid": age > 30}
        for age, job in [(20, "admin"), (30, "services"), (40, "admin"), (50, "services")]
    ]
    import_history(client, loans)
    (age,) = [
        f for f in client.get("/v1/policies/p").json()["schema"]["fields"] if f["name"] == "age"
    ]
    assert age["mean"] == 35 and age["std"] == pytest.approx(np.std([20, 30, 40, 50]))
    decisions = decide(client, [{"age": 60, "job": "admin"}, {"age": 18, "job": "services"}])
    assert decisions[0]["model_version"] == 1


BAD_LOANS = [
    # (policy form, loans, expected loc, expected type)
    ("vector", [[0.1, 0.2, 0.3], [0.1, 0.2], [0.0, 0.0, 0.0]], [1, "applicant"], "too_short"),
    ("vector", [[0.1, 0.2, 0.3], [0.1, "x", 0.3]], [1, "applicant", 1], "float_type"),
    ("vector", [[0.1, 0.2, 0.3], [0.1, 0.2, 1e300]], [1, "applicant", 2], "value_out_of_range"),
    ("schema", [{"age": 30, "job": "admin"}, {"age": 30, "job": "pilot"}], [1, "applicant", "job"],
     "literal_error"),
    ("schema", [{"age": 30, "job": "admin"}, {"job": "admin"}], [1, "applicant", "age"], "missing"),
]  # fmt: skip


@pytest.mark.parametrize(("form", "rows", "where", "kind"), BAD_LOANS)
def test_a_bad_loan_refuses_the_whole_book(client, db_path, form, rows, where, kind):
    if form == "schema":
        create_policy(client, features=None, schema=SCHEMA)
    else:
        create_policy(client)
    before = db_dump(db_path)
    loans = [{"applicant": x, "repaid": True} for x in rows]
    response = client.post("/v1/policies/p/history", json={"loans": loans})
    assert response.status_code == 422, response.text
    (problem,) = response.json()["detail"]
    assert problem["loc"] == ["body", "loans", *where] and problem["type"] == kind
    assert db_dump(db_path) == before  # nothing stored, no statistics frozen
    # nor learnt: the next decide is still the cold start
    good = [{"applicant": rows[0], "repaid": True}]
    assert all(d["model_version"] == 0 for d in decide(client, [r["applicant"] for r in good]))


@pytest.mark.parametrize(
    ("body", "loc", "kind"),
    [
        ({"loans": []}, ["body", "loans"], "too_short"),
        ({"loans": [{"applicant": [0, 0, 0]}]}, ["body", "loans", 0, "repaid"], "missing"),
        (
            {"loans": [{"applicant": [0, 0, 0], "repaid": "yes"}]},
            ["body", "loans", 0, "repaid"],
            "bool_type",
        ),
        (
            {"loans": [{"applicant": [0, 0, 0], "repaid": True, "id": 1}]},
            ["body", "loans", 0, "id"],
            "extra_forbidden",
        ),
    ],
)
def test_malformed_bodies_are_422_naming_the_field(client, db_path, body, loc, kind):
    create_policy(client)
    before = db_dump(db_path)
    response = client.post("/v1/policies/p/history", json=body)
    assert response.status_code == 422, response.text
    assert [(p["loc"], p["type"]) for p in response.json()["detail"]] == [(loc, kind)]
    assert db_dump(db_path) == before


def test_size_limit_and_unknown_policy(open_app, db_path):
    with open_app(max_outcomes_per_request=5) as client:
        create_policy(client)
        before = table_counts(db_path)
        response = client.post("/v1/policies/p/history", json={"loans": loan_book(0, 6)})
        assert response.status_code == 422
        assert response.json()["detail"][0]["loc"] == ["body", "loans"]
        assert response.json()["detail"][0]["type"] == "too_long"
        assert import_history(client, loan_book(0, 5))["imported"] == 5
        response = client.post("/v1/policies/nobody/history", json={"loans": loan_book(0, 1)})
        assert response.status_code == 404
        assert response.json()["detail"][0]["loc"] == ["path", "name"]
    after = table_counts(db_path)
    assert after["decisions"] == before["decisions"] + 5
    assert after["outcomes"] == before["outcomes"] + 5


def _report(client, decisions, repaid: bool) -> None:
    accepted = [(d["decision_id"], repaid) for d in decisions if d["accept"]]
    assert accepted
    feedback(client, accepted)


def _session(client, name, restart_at=None, reopen=None):
    """Book, decide, feedback, a second book after the checkpoint, decide, feedback, decide.

    ``restart_at``: the step after which ``reopen()`` gives a fresh app on the same file.
    Returns every decision's returned fields, and the final stats.
    """
    rng = np.random.default_rng(5)
    out = []
    steps = [
        lambda c: import_history(c, loan_book(10, 30), name),
        lambda c: out.append(decide(c, applicants(rng, 8), name)),
        lambda c: _report(c, out[-1], True),
        lambda c: import_history(c, loan_book(11, 20), name),
        lambda c: out.append(decide(c, applicants(rng, 8), name)),
        lambda c: _report(c, out[-1], False),
        lambda c: import_history(c, loan_book(12, 10), name),
        lambda c: out.append(decide(c, applicants(rng, 8), name)),
    ]
    for i, step in enumerate(steps):
        step(client)
        if i == restart_at:
            client = reopen()
    decisions = [[{k: d[k] for k in RETURNED} for d in batch] for batch in out]
    return decisions, stats(client, name)


@pytest.mark.parametrize("restart_at", [0, 3, 5, 6])
@pytest.mark.parametrize(
    ("algorithm", "params"),
    [("plot", {}), ("neuralucb", {}), ("plot", {"margin_count": "leverage"})],
    ids=["plot", "neuralucb", "plot-leverage"],
)
def test_a_restart_replays_the_books_in_their_place(
    open_app, tmp_path, algorithm, params, restart_at
):
    with open_app(tmp_path / "twin.db") as twin:
        create_policy(twin, "p", algorithm=algorithm, params={"seed": 4, **params})
        expected, expected_stats = _session(twin, "p")

    path = tmp_path / "restarted.db"
    apps = [open_app(path)]
    first = apps[0].__enter__()
    create_policy(first, "p", algorithm=algorithm, params={"seed": 4, **params})

    def reopen():
        apps[-1].__exit__(None, None, None)
        apps.append(open_app(path))
        return apps[-1].__enter__()

    try:
        got, got_stats = _session(first, "p", restart_at, reopen)
    finally:
        apps[-1].__exit__(None, None, None)
    assert got == expected
    assert got_stats == expected_stats
    assert got_stats["history"] == 60 and got_stats["decisions"] == 24
