"""Restarts: a new app on the same file goes on exactly where the old one stopped."""

from __future__ import annotations

import sqlite3

import numpy as np
from api_helpers import applicants, create_policy, decide, feedback, table_counts

RETURNED = ("accept", "p_base", "p_decide", "exploratory", "pseudo_labelled", "model_version")


def mostly_repaid(x: list[float]) -> bool:
    return x[0] + x[1] > -1  # about 70% repaid: every policy keeps accepting some


def _drive(client, name, rng_seed, steps, pending_ids, start=0):
    """Decide a batch per step; the outcomes arrive late (one step later) and partly."""
    rng = np.random.default_rng(rng_seed)
    out = []
    for step in range(start + steps):
        batch = applicants(rng, 8)
        if step < start:
            continue
        if pending_ids[name]:
            feedback(client, pending_ids[name])
        decisions = decide(client, batch, name)
        out.append([{k: d[k] for k in RETURNED} for d in decisions])
        # the accepted applicants' outcomes arrive one step later (delayed feedback)
        pending_ids[name] = [
            (d["decision_id"], mostly_repaid(x))
            for d, x in zip(decisions, batch, strict=True)
            if d["accept"]
        ]
    return out


def test_restart_continues_like_an_uninterrupted_twin(open_app, tmp_path):
    names = {"plot": "plot", "ucb": "neuralucb", "linucb": "neural_linucb", "eg": "egreedy"}
    twin_path, crash_path = tmp_path / "twin.db", tmp_path / "restarted.db"
    twin_out, restarted_out = {}, {}
    twin_pending: dict = {n: [] for n in names}
    restarted_pending: dict = {n: [] for n in names}

    with open_app(twin_path) as twin:
        for name, algorithm in names.items():
            create_policy(twin, name, algorithm=algorithm, params={"seed": 7})
            twin_out[name] = _drive(twin, name, 1, 6, twin_pending)

    with open_app(crash_path) as first:
        for name, algorithm in names.items():
            create_policy(first, name, algorithm=algorithm, params={"seed": 7})
            restarted_out[name] = _drive(first, name, 1, 3, restarted_pending)
        # outcomes received after the last decide (after the checkpoint) before the stop
        for name in names:
            assert restarted_pending[name]
            feedback(first, restarted_pending[name])
            restarted_pending[name] = []
        before = first.get("/v1/policies").json()["policies"]
    counts = table_counts(crash_path)

    with open_app(crash_path) as second:
        after = second.get("/v1/policies").json()["policies"]
        assert [p["stats"] for p in after] == [p["stats"] for p in before]
        assert table_counts(crash_path) == counts
        for name in names:
            restarted_out[name] += _drive(second, name, 1, 3, restarted_pending, start=3)

    # Both sent step 2's late outcomes before step 3's decide, the restarted one before it
    # stopped: the same outcomes before the same decide, so the same decisions exactly.
    for name in names:
        assert len(restarted_out[name]) == 6
        assert restarted_out[name] == twin_out[name], name
    assert twin_out["plot"][5][0]["model_version"] == 5


def test_restart_keeps_decisions_outcomes_and_model(open_app, db_path):
    batch = [[1.0, -1.0, 0.5], [-1.0, 1.0, 2.0], [0.1, 0.2, 0.3]]
    with open_app() as client:
        create_policy(client, params={"seed": 1})
        first = decide(client, batch)
        feedback(client, [(d["decision_id"], i % 2 == 0) for i, d in enumerate(first)])
        second = decide(client, batch)
        records = {
            d["decision_id"]: client.get(f"/v1/decisions/{d['decision_id']}").json()
            for d in first + second
        }
    with sqlite3.connect(db_path) as connection:
        (version,) = connection.execute("SELECT model_version FROM checkpoints").fetchone()
    assert version == 1
    with open_app() as client:
        for decision_id, record in records.items():
            assert client.get(f"/v1/decisions/{decision_id}").json() == record
        stats = client.get("/v1/policies/p").json()["stats"]
        assert stats["decisions"] == 6 and stats["outcomes"] == 3 and stats["model_version"] == 1
        # the same outcome again is still a duplicate; the model goes on from version 1
        assert feedback(client, [(first[0]["decision_id"], True)])[0]["status"] == "duplicate"
        assert decide(client, batch)[0]["model_version"] == 2
