"""The outcome classification of a feedback request: a pure function of the items and of what is
stored, so every rule of the feedback table (docs/SERVICE.md) is in one place and testable alone.

The store reads the items' decisions inside its write transaction and calls
:func:`classify_outcomes`; only what it classifies as new is inserted. This is the one place that
refuses unknown decision ids (the engine's earlier look-up only chooses which policies to lock).
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass

from service.core.errors import Conflict, Loc, NotFound, Problem
from service.domain import (
    DecisionState,
    FeedbackStatus,
    OutcomeItem,
    OutcomeSource,
    StoredDecision,
)

OUTCOMES_LOC: Loc = ("body", "outcomes")


@dataclass(frozen=True)
class Classified:
    """An accepted request: a status per item, and the new outcomes to store, in item order."""

    statuses: list[FeedbackStatus]
    new: list[tuple[StoredDecision, bool]]


def classify_outcomes(
    items: Sequence[OutcomeItem],
    known: Mapping[str, StoredDecision],
    only_policy: int | None = None,
) -> Classified:
    """Classify each item against its stored decision and the earlier items of the request.

    Parameters
    ----------
    items
        The request's outcomes, in order.
    known
        The stored decision of each item's ``decision_id`` that exists (others are absent).
    only_policy
        If given, an item whose decision belongs to another policy is unknown (a policy's own
        feedback route).

    Returns
    -------
    Classified
        ``recorded`` for a new outcome (the first item of a decision without one), ``duplicate``
        for the outcome already stored or given by an earlier item.

    Raises
    ------
    NotFound
        Some ``decision_id`` is unknown (or of another policy): every such item is named, and
        this wins over conflicts.
    Conflict
        Some item is a rejected decision, a decision dropped at its deadline, or contradicts the
        stored outcome or an earlier item: every such item is named.

    Examples
    --------
    >>> pending = StoredDecision(1, 7, DecisionState.PENDING, b"")
    >>> items = [OutcomeItem("a", True), OutcomeItem("a", True)]
    >>> [str(s) for s in classify_outcomes(items, {"a": pending}).statuses]
    ['recorded', 'duplicate']
    """
    missing: list[Problem] = []
    conflicts: list[Problem] = []
    statuses: list[FeedbackStatus] = []
    seen: dict[str, tuple[int, bool]] = {}  # decision id -> (first item index, repaid)
    new: list[tuple[StoredDecision, bool]] = []
    for i, item in enumerate(items):
        loc: Loc = (*OUTCOMES_LOC, i, "decision_id")
        repaid_loc: Loc = (*OUTCOMES_LOC, i, "repaid")
        row = known.get(item.decision_id)
        if row is None or (only_policy is not None and row.policy_id != only_policy):
            where = "" if row is None else " in this policy"
            missing.append(Problem(loc, f"unknown decision_id{where}", "not_found"))
        elif row.state == DecisionState.REJECTED:
            conflicts.append(
                Problem(
                    loc,
                    "the applicant was rejected: a rejected decision takes no outcome",
                    "rejected_decision",
                )
            )
        elif row.state == DecisionState.EXPIRED:
            at = row.expired_at.isoformat() if row.expired_at is not None else "an unknown time"
            conflicts.append(
                Problem(
                    loc,
                    f"the outcome deadline passed at {at} and the decision was dropped: "
                    "it takes no outcome",
                    "expired",
                )
            )
        elif row.repaid is not None:
            if row.repaid == item.repaid:
                statuses.append(FeedbackStatus.DUPLICATE)
            else:
                why = (
                    "counted as a default at its outcome deadline"
                    if row.source == OutcomeSource.DEADLINE
                    else "already recorded"
                )
                conflicts.append(
                    Problem(
                        repaid_loc,
                        f"outcome {why} as repaid={str(row.repaid).lower()}",
                        "conflicting_outcome",
                    )
                )
        elif item.decision_id in seen:
            first, repaid = seen[item.decision_id]
            if repaid == item.repaid:
                statuses.append(FeedbackStatus.DUPLICATE)
            else:
                conflicts.append(
                    Problem(
                        repaid_loc,
                        f"contradicts item {first} of this request",
                        "conflicting_outcome",
                    )
                )
        else:
            seen[item.decision_id] = (i, item.repaid)
            new.append((row, item.repaid))
            statuses.append(FeedbackStatus.RECORDED)
    if missing:
        raise NotFound(missing)
    if conflicts:
        raise Conflict(conflicts)
    return Classified(statuses, new)
