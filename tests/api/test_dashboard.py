"""The dashboard over HTTP: its JSON against the API's stats, the bucketing, the login and its
cookie, the errors, and the stored decide latency. (The page in a real browser:
``test_dashboard_browser.py``.)"""

from __future__ import annotations

import itertools
import re
import sqlite3
from datetime import UTC, datetime, timedelta

import numpy as np
import pytest
from api_helpers import applicants, create_policy, decide, feedback, label

from service.db.migrate import alembic_config

KEY = "dashboard-s3cret"


def _drive(client, name: str, batches: int, rng: np.random.Generator, size: int = 4) -> None:
    """``batches`` decides; the outcome of every other accepted loan, right away."""
    for b in range(batches):
        xs = applicants(rng, size)
        decisions = decide(client, xs, name)
        known = [
            (d["decision_id"], label(x))
            for i, (d, x) in enumerate(zip(decisions, xs, strict=True))
            if d["accept"] and (i + b) % 2 == 0
        ]
        if known:
            feedback(client, known)


def _stats(client, name: str) -> dict:
    response = client.get(f"/v1/policies/{name}")
    assert response.status_code == 200
    return response.json()["stats"]


def test_series_add_up_to_the_policy_stats(client):
    create_policy(client, "p")
    _drive(client, "p", 12, np.random.default_rng(1))
    stats = _stats(client, "p")
    dash = client.get("/v1/dashboard/policies/p").json()

    assert dash["stats"] == stats
    assert dash["batches"] == 12
    series = dash["series"]
    assert len(series) == 12  # fewer batches than points: one bucket each
    assert [b["first_batch"] for b in series] == list(range(1, 13))
    total = lambda key: sum(b[key] for b in series)  # noqa: E731
    assert total("decisions") == stats["decisions"] == 48
    assert total("accepted") == stats["accepted"]
    assert total("exploratory") == stats["exploratory"]
    assert total("outcomes") == stats["outcomes"]
    assert total("pending") == stats["pending"]
    assert total("repaid") == stats["repaid"] and total("defaulted") == stats["defaulted"]
    assert series[-1]["cumulative_reward"] == stats["reward"]
    assert series[-1]["model_version"] == stats["model_version"] == 11
    assert series[0]["accepted"] == 4 and series[0]["exploratory"] == 4  # the cold start
    assert all(b["accept_rate"] == b["accepted"] / b["decisions"] for b in series)
    assert dash["accept_rate"] == stats["accepted"] / stats["decisions"]
    # PLOT's pseudo-labels come from the decisions as returned
    assert total("pseudo_labelled") >= total("pseudo_accepted")
    assert sum(a["count"] for a in dash["pending_by_age"]) == stats["pending"]
    assert dash["pending_by_age"][0]["count"] == stats["pending"]  # all under an hour old
    last = dash["last_decide"]
    assert last["model_version"] == 11 and 0 < last["seconds"] < 60


def test_a_late_outcome_counts_in_the_batch_of_its_decision(client):
    create_policy(client, "p", algorithm="greedy")
    first = decide(client, [[1.0, 1.0, 1.0], [2.0, 2.0, 2.0]], "p")  # cold start: both accepted
    decide(client, [[1.0, 0.0, 0.0]], "p")
    feedback(client, [(first[0]["decision_id"], True), (first[1]["decision_id"], False)])
    series = client.get("/v1/dashboard/policies/p").json()["series"]
    assert [(b["repaid"], b["defaulted"], b["reward"]) for b in series] == [(1, 1, 0), (0, 0, 0)]
    assert [b["outcomes"] for b in series] == [2, 0]


def test_buckets_are_bounded_and_cover_every_batch(client):
    create_policy(client, "g", algorithm="greedy", params={"steps": 1, "hidden": 2})
    _drive(client, "g", 23, np.random.default_rng(2), size=2)
    for points in (1, 5, 7, 23, 500):
        dash = client.get("/v1/dashboard/policies/g", params={"points": points}).json()
        series = dash["series"]
        assert len(series) == min(points, 23) and dash["points"] == points
        assert series[0]["first_batch"] == 1 and series[-1]["last_batch"] == 23
        for before, after in itertools.pairwise(series):
            assert after["first_batch"] == before["last_batch"] + 1
        sizes = [b["last_batch"] - b["first_batch"] + 1 for b in series]
        assert max(sizes) - min(sizes) <= 1
        assert sum(b["decisions"] for b in series) == 46
        assert series[-1]["cumulative_reward"] == _stats(client, "g")["reward"]


def test_pending_loans_by_age(client):
    create_policy(client, "g", algorithm="greedy")
    engine = client.app.state.engine
    now = datetime.now(UTC)
    for days, n in ((40, 1), (3, 2), (0, 3)):  # decided 40 days, 3 days and just now ago
        engine.clock = lambda days=days: now - timedelta(days=days, seconds=1)
        decide(client, applicants(np.random.default_rng(days), n), "g")
    ages = client.get("/v1/dashboard/policies/g").json()["pending_by_age"]
    accepted = _stats(client, "g")["pending"]
    counts = {a["label"]: a["count"] for a in ages}
    assert sum(counts.values()) == accepted
    assert counts[">= 30 d"] == 1  # the cold start's one applicant
    assert counts["1 - 7 d"] + counts["< 1 h"] == accepted - 1
    assert counts["1 h - 1 d"] == counts["7 - 30 d"] == 0
    assert [a["min_age_seconds"] for a in ages] == [0, 3600, 86400, 7 * 86400, 30 * 86400]
    assert ages[-1]["max_age_seconds"] is None


def test_empty_policy_and_no_policies(client):
    page = client.get("/dashboard")
    assert page.status_code == 200 and 'id="no-policies"' in page.text
    assert client.get("/v1/dashboard").json() == {"policies": []}
    create_policy(client, "fresh")
    dash = client.get("/v1/dashboard/policies/fresh").json()
    assert dash["series"] == [] and dash["batches"] == 0
    assert dash["accept_rate"] is None and dash["last_decide"] is None
    page = client.get("/dashboard")
    assert page.status_code == 200 and 'data-policy="fresh"' in page.text


def test_page_shows_the_api_numbers(client):
    create_policy(client, "older", algorithm="greedy")
    create_policy(client, "p")
    _drive(client, "p", 5, np.random.default_rng(3))
    page = client.get("/dashboard")  # the newest policy by default
    assert page.status_code == 200
    assert page.headers["content-type"].startswith("text/html")
    csp = page.headers["content-security-policy"]
    assert "script-src 'self'" in csp and "frame-ancestors 'none'" in csp
    stats = _stats(client, "p")
    fields = dict(re.findall(r'data-field="([\w.]+)">([^<]*)<', page.text))
    for key in ("decisions", "accepted", "outcomes", "pending", "reward", "model_version"):
        assert fields[f"stats.{key}"] == str(stats[key]), key
    per_mille = round(1000 * stats["accepted"] / stats["decisions"])
    assert fields["accept_rate"] == f"{per_mille // 10}.{per_mille % 10}%"
    assert 'id="chart-pseudo"' in page.text  # a PLOT policy
    # the other policy, chosen by name: no PLOT panel
    other = client.get("/dashboard", params={"policy": "older"})
    assert other.status_code == 200 and 'id="chart-pseudo"' not in other.text
    assert 'data-field="stats.decisions">0<' in other.text
    script = client.get("/dashboard/static/dashboard.js")
    assert script.status_code == 200 and "text/javascript" in script.headers["content-type"]
    assert client.get("/dashboard/static/dashboard.css").status_code == 200


def test_bad_requests_get_the_api_error_shape(client):
    create_policy(client, "p")
    cases = [
        ("/v1/dashboard/policies/nope", 404, ["path", "name"]),
        ("/v1/dashboard/policies/p?points=0", 422, ["query", "points"]),
        ("/v1/dashboard/policies/p?points=501", 422, ["query", "points"]),
        ("/v1/dashboard/policies/p?points=ten", 422, ["query", "points"]),
        ("/dashboard?policy=nope", 404, ["query", "policy"]),
        ("/dashboard/static/..%2Fmain.py", 404, ["path"]),
        ("/dashboard/static/other.js", 404, ["path", "filename"]),
    ]
    for url, status, loc in cases:
        response = client.get(url)
        assert response.status_code == status, url
        [problem] = response.json()["detail"]
        assert problem["loc"][: len(loc)] == loc, url
        assert set(problem) == {"loc", "msg", "type"}


def test_openapi_documents_the_json_endpoints_only(client):
    spec = client.get("/openapi.json").json()
    paths = spec["paths"]
    assert "/v1/dashboard" in paths and "/v1/dashboard/policies/{name}" in paths
    assert not any(p.startswith("/dashboard") for p in paths)
    ok = paths["/v1/dashboard/policies/{name}"]["get"]["responses"]["200"]
    assert ok["content"]["application/json"]["schema"]["$ref"].endswith("/PolicyDashboard")
    assert "cumulative_reward" in spec["components"]["schemas"]["DashboardBucket"]["properties"]


def test_without_a_key_it_is_open(client):
    assert client.get("/dashboard").status_code == 200
    assert client.get("/v1/dashboard").status_code == 200
    login = client.get("/dashboard/login", follow_redirects=False)
    assert login.status_code == 303 and login.headers["location"] == "/dashboard"
    assert 'id="logout"' not in client.get("/dashboard").text


def test_login_cookie_and_logout(open_app):
    with open_app(api_key=KEY) as client:
        client.headers["Authorization"] = f"Bearer {KEY}"
        create_policy(client)
        del client.headers["Authorization"]
        # no key, no session: the page sends to the login form, the JSON is a 401
        page = client.get("/dashboard", follow_redirects=False)
        assert page.status_code == 303 and page.headers["location"] == "/dashboard/login"
        refused = client.get("/v1/dashboard")
        assert refused.status_code == 401 and refused.headers["www-authenticate"] == "Bearer"
        assert refused.json()["detail"][0]["type"] == "missing_api_key"
        form = client.get("/dashboard/login")
        assert form.status_code == 200 and 'method="post"' in form.text and KEY not in form.text
        # the API key header opens the JSON too; a wrong one does not
        assert client.get("/v1/dashboard", headers={"Authorization": f"Bearer {KEY}"}).is_success
        wrong = client.get("/v1/dashboard", headers={"Authorization": "Bearer nope"})
        assert wrong.status_code == 401 and wrong.json()["detail"][0]["type"] == "invalid_api_key"

        bad = client.post("/dashboard/login", data={"key": "guess"}, follow_redirects=False)
        assert bad.status_code == 401 and 'id="login-error"' in bad.text
        assert "set-cookie" not in bad.headers
        good = client.post("/dashboard/login", data={"key": KEY}, follow_redirects=False)
        assert good.status_code == 303 and good.headers["location"] == "/dashboard"
        cookie = good.headers["set-cookie"]
        attributes = {part.strip().split("=")[0].lower() for part in cookie.split(";")}
        assert {"httponly", "path", "max-age"} <= attributes
        assert "samesite=strict" in cookie.lower()
        assert "secure" not in attributes  # plain http here; set over https
        value = cookie.split(";")[0].split("=", 1)[1]
        assert KEY not in value and KEY not in good.headers["location"]
        # the session opens the page and the JSON, but not the rest of the API
        assert client.get("/dashboard").status_code == 200
        assert 'id="logout"' in client.get("/dashboard").text
        assert client.get("/v1/dashboard/policies/p").status_code == 200
        assert client.get("/v1/policies").status_code == 401
        # a tampered cookie is refused
        sid, expires, signature = value.split(".")
        for forged in (
            f"{sid}.{int(expires) + 9999}.{signature}",
            f"{sid[::-1]}.{expires}.{signature}",
            f"{sid}.{expires}.{'0' * len(signature)}",
            KEY,
        ):
            client.cookies.set("plot_dashboard_session", forged)
            assert client.get("/v1/dashboard").status_code == 401, forged
        client.cookies.set("plot_dashboard_session", value)
        assert client.get("/v1/dashboard").status_code == 200
        # logout deletes the cookie and revokes the session: the old value no longer works
        out = client.post("/dashboard/logout", follow_redirects=False)
        assert out.status_code == 303 and out.headers["location"] == "/dashboard/login"
        assert 'plot_dashboard_session=""' in out.headers["set-cookie"]
        client.cookies.set("plot_dashboard_session", value)
        assert client.get("/v1/dashboard").status_code == 401
        assert client.get("/dashboard", follow_redirects=False).status_code == 303


def test_latency_is_stored_and_a_0001_database_upgrades(db_path, open_app):
    from alembic import command

    command.upgrade(alembic_config(url=f"sqlite:///{db_path}"), "0001")
    with sqlite3.connect(db_path) as db:
        columns = {row[1] for row in db.execute("PRAGMA table_info(checkpoints)")}
    assert "decide_seconds" not in columns
    with open_app() as client:  # start-up upgrades to head
        create_policy(client, "p")
        decide(client, applicants(np.random.default_rng(4), 3), "p")
        seconds = client.get("/v1/dashboard/policies/p").json()["last_decide"]["seconds"]
    with sqlite3.connect(db_path) as db:
        stored = db.execute("SELECT decide_seconds FROM checkpoints").fetchone()[0]
        assert stored == pytest.approx(seconds) and stored > 0
        db.execute("UPDATE checkpoints SET decide_seconds = NULL")  # as written before 0002
    with open_app() as client:
        assert client.get("/v1/dashboard/policies/p").json()["last_decide"]["seconds"] is None
        page = client.get("/dashboard").text
        assert 'data-field="last_decide.seconds">-<' in page
