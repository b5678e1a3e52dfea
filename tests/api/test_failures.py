"""When the database refuses a write, nothing is half-done: not in the file, not in memory.

The failure is real: a SQLite trigger that makes inserts fail while it exists (it writes to a
table that does not exist: an OperationalError, as from a database that cannot write; a
RAISE(ABORT) would be a constraint the request broke, a 409).
"""

from __future__ import annotations

import sqlite3

from api_helpers import create_policy, db_dump, decide, feedback


def _fail_inserts_into(db_path, table: str, on: bool) -> None:
    with sqlite3.connect(db_path) as connection:
        if on:
            connection.execute(
                f"CREATE TRIGGER fail_{table} BEFORE INSERT ON {table} "
                "BEGIN INSERT INTO disk_on_fire VALUES (1); END"
            )
        else:
            connection.execute(f"DROP TRIGGER fail_{table}")


def _run(open_app, path, inject: bool):
    """decide, feedback, decide, decide; with ``inject``, a refused decide and a refused
    feedback in between. Returns the last decisions (ids left out)."""
    batch = [[1.0, 2.0, 3.0], [-1.0, 0.5, -2.0], [0.3, -0.2, 0.1]]
    with open_app(path) as client:
        create_policy(client, params={"seed": 9})
        first = decide(client, batch)
        if inject:
            before = db_dump(path)
            _fail_inserts_into(path, "outcomes", True)
            response = client.post(
                "/v1/feedback",
                json={
                    "outcomes": [
                        {"decision_id": d["decision_id"], "repaid": i == 0}
                        for i, d in enumerate(first)
                    ]
                },
            )
            assert response.status_code == 503
            assert response.json()["detail"][0]["type"] == "database_error"
            _fail_inserts_into(path, "outcomes", False)
            assert db_dump(path) == before
        feedback(client, [(d["decision_id"], i == 0) for i, d in enumerate(first)])
        decide(client, batch)
        if inject:
            before = db_dump(path)
            _fail_inserts_into(path, "decisions", True)
            response = client.post("/v1/policies/p/decide", json={"applicants": batch})
            assert response.status_code == 503
            _fail_inserts_into(path, "decisions", False)
            assert db_dump(path) == before  # no decision, no checkpoint
        last = decide(client, batch)
        return [{k: v for k, v in d.items() if k != "decision_id"} for d in last]


def test_failed_commits_leave_no_trace(open_app, tmp_path):
    # The refused decide had trained the live model and drawn from its generator; the engine
    # dropped it and reloaded the stored state, so what follows is the twin's, exactly.
    clean = _run(open_app, tmp_path / "clean.db", inject=False)
    injected = _run(open_app, tmp_path / "injected.db", inject=True)
    assert injected == clean
    assert clean[0]["model_version"] == 2
