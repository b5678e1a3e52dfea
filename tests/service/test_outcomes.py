"""The outcome classification, rule by rule: a table of stored decisions, items and answers."""

from __future__ import annotations

from datetime import UTC, datetime

import pytest

from service.core.errors import Conflict, NotFound
from service.domain import (
    DecisionState,
    FeedbackStatus,
    OutcomeItem,
    OutcomeSource,
    StoredDecision,
)
from service.outcomes import classify_outcomes

AT = datetime(2026, 1, 1, tzinfo=UTC)
STORED = {
    "pending": StoredDecision(1, 1, DecisionState.PENDING, b"p"),
    "other": StoredDecision(2, 2, DecisionState.PENDING, b"o"),
    "rejected": StoredDecision(3, 1, DecisionState.REJECTED, b"r"),
    "expired": StoredDecision(4, 1, DecisionState.EXPIRED, b"e", expired_at=AT),
    "repaid": StoredDecision(5, 1, DecisionState.RESOLVED, b"y", None, True, OutcomeSource.CLIENT),
    "deadline": StoredDecision(
        6, 1, DecisionState.RESOLVED, b"d", None, False, OutcomeSource.DEADLINE
    ),
}
R, D = FeedbackStatus.RECORDED, FeedbackStatus.DUPLICATE

# (case, items as (decision id, repaid), only_policy, statuses | (error, [(loc tail, type)]))
CASES = [
    ("a new outcome", [("pending", True)], None, [R]),
    ("two policies at once", [("pending", True), ("other", False)], None, [R, R]),
    ("the stored outcome again", [("repaid", True)], None, [D]),
    ("the deadline's default again", [("deadline", False)], None, [D]),
    ("an earlier item again", [("pending", False), ("pending", False)], None, [R, D]),
    ("unknown", [("nope", True)], None, (NotFound, [((0, "decision_id"), "not_found")])),
    (
        "another policy's, on a policy's route",
        [("pending", True), ("other", True)],
        1,
        (NotFound, [((1, "decision_id"), "not_found")]),
    ),
    (
        "rejected",
        [("rejected", True)],
        None,
        (Conflict, [((0, "decision_id"), "rejected_decision")]),
    ),
    ("expired", [("expired", False)], None, (Conflict, [((0, "decision_id"), "expired")])),
    (
        "contradicts the stored outcome",
        [("repaid", False)],
        None,
        (Conflict, [((0, "repaid"), "conflicting_outcome")]),
    ),
    (
        "contradicts the deadline's default",
        [("deadline", True)],
        None,
        (Conflict, [((0, "repaid"), "conflicting_outcome")]),
    ),
    (
        "contradicts an earlier item",
        [("pending", True), ("pending", False)],
        None,
        (Conflict, [((1, "repaid"), "conflicting_outcome")]),
    ),
    (
        "unknown wins over conflicts, every bad item named",
        [("rejected", True), ("nope", True), ("gone", False)],
        None,
        (NotFound, [((1, "decision_id"), "not_found"), ((2, "decision_id"), "not_found")]),
    ),
    (
        "every conflict named",
        [("rejected", True), ("pending", True), ("expired", True)],
        None,
        (Conflict, [((0, "decision_id"), "rejected_decision"), ((2, "decision_id"), "expired")]),
    ),
]


@pytest.mark.parametrize(
    ("case", "items", "only_policy", "expected"), CASES, ids=[c[0] for c in CASES]
)
def test_classification(case, items, only_policy, expected):
    outcome_items = [OutcomeItem(decision_id, repaid) for decision_id, repaid in items]
    if isinstance(expected, list):
        classified = classify_outcomes(outcome_items, STORED, only_policy)
        assert classified.statuses == expected
        new = [(row.id, repaid) for row, repaid in classified.new]
        first = {}
        for (decision_id, repaid), status in zip(items, expected, strict=True):
            if status == R:
                first[STORED[decision_id].id] = repaid
        assert new == list(first.items())
        return
    error, problems = expected
    with pytest.raises(error) as raised:
        classify_outcomes(outcome_items, STORED, only_policy)
    assert [(p.loc, p.type) for p in raised.value.problems] == [
        (("body", "outcomes", *tail), kind) for tail, kind in problems
    ]


def test_the_messages_say_why():
    with pytest.raises(Conflict) as raised:
        classify_outcomes(
            [OutcomeItem("deadline", True), OutcomeItem("expired", True)], STORED, None
        )
    first, second = (p.msg for p in raised.value.problems)
    assert "counted as a default at its outcome deadline" in first
    assert AT.isoformat() in second
    with pytest.raises(NotFound) as raised:
        classify_outcomes([OutcomeItem("other", True)], STORED, 1)
    assert raised.value.problems[0].msg == "unknown decision_id in this policy"


def test_nothing_new_is_nothing_to_store():
    classified = classify_outcomes([OutcomeItem("repaid", True)], STORED)
    assert classified.new == [] and classified.statuses == [D]
