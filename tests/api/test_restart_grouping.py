"""A reload learns the outcomes stored after the checkpoint in the groups they were first learnt
in: one ``learn`` per feedback call, as the process that never stopped did."""

from __future__ import annotations

import sqlite3

import numpy as np
import pytest
import torch
from api_helpers import applicants, create_policy, decide, feedback

from service.live import deserialise_state

PARAMS = {"seed": 3, "steps": 20, "hidden": 16}


def _before_the_stop(client, algorithm: str, params: dict, rng: np.random.Generator) -> None:
    """Two decides; the second's outcomes arrive in three feedback calls, all after the
    checkpoint of that decide: three learn groups for the reload to replay."""
    create_policy(client, "p", algorithm=algorithm, params={**PARAMS, **params})
    for _ in range(2):
        decisions = decide(client, applicants(rng, 24), "p")
        accepted = [(d["decision_id"], i % 3 != 0) for i, d in enumerate(decisions) if d["accept"]]
    assert len(accepted) >= 3
    for part in np.array_split(np.arange(len(accepted)), 3):
        feedback(client, [accepted[i] for i in part])


def _next_decide(client, rng: np.random.Generator) -> list[float]:
    return [d["p_decide"] for d in decide(client, applicants(rng, 24), "p")]


@pytest.mark.parametrize(
    ("algorithm", "params", "key"),
    [
        ("neuralucb", {}, "z_diag"),
        ("neural_linucb", {}, "design"),
        ("plot", {"margin_count": "leverage"}, "leverage_design"),
        # round 22's candidate: created and decided over HTTP, restarted from the database
        (
            "plot",
            {"margin_count": "leverage", "margin_novelty": True, "margin_after": 54},
            "leverage_design",
        ),
        # round 23's: its counts of each applicant's rejections are in the checkpoint too
        (
            "plot",
            {
                "margin_count": "leverage",
                "margin_novelty": True,
                "margin_after": 54,
                "margin_recurrence": True,
            },
            "rejections",
        ),
    ],
)
def test_reload_learns_late_outcomes_in_their_feedback_groups(
    algorithm, params, key, open_app, tmp_path
):
    rng = np.random.default_rng(5)
    with open_app(tmp_path / "twin.db") as twin:
        _before_the_stop(twin, algorithm, params, rng)
        expected = _next_decide(twin, rng)

    rng = np.random.default_rng(5)
    with open_app(tmp_path / "restarted.db") as first:
        _before_the_stop(first, algorithm, params, rng)
    with open_app(tmp_path / "restarted.db") as second:  # a new process: only the database
        got = _next_decide(second, rng)
    assert got == expected
    # and the design the next decide checkpointed is the same bit for bit: summed group by group
    # as the outcomes came, not as one block (float sums depend on the grouping)
    twin_state, restarted_state = (_checkpoint(tmp_path / f) for f in ("twin.db", "restarted.db"))
    assert torch.equal(twin_state[key], restarted_state[key])


def _checkpoint(path) -> dict:
    with sqlite3.connect(path) as connection:
        (state,) = connection.execute("SELECT state FROM checkpoints").fetchone()
    return deserialise_state(state)
