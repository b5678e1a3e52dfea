"""The service's domain types: states, the policy specification, records and results.

Plain frozen dataclasses and ``StrEnum``\\ s, shared by the engine, the store and the API. Nothing
here knows HTTP, SQL or torch: the store maps these to rows (:mod:`service.db.store`), the API to
JSON bodies (:mod:`service.schemas`). A ``StrEnum`` member is its string (``"pending" ==
DecisionState.PENDING``), so what is stored and what is sent are the strings named here.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from datetime import datetime
from enum import StrEnum
from typing import Any

import numpy as np


class DecisionState(StrEnum):
    """Where a stored decision stands (the ``decisions.state`` column)."""

    REJECTED = "rejected"
    """the applicant was refused: a rejected decision takes no outcome"""
    PENDING = "pending"
    """accepted, no outcome yet"""
    RESOLVED = "resolved"
    """accepted, its outcome stored (from the client, the deadline or a bulk load)"""
    EXPIRED = "expired"
    """accepted, dropped at its outcome deadline (``deadline_action`` drop): never learnt"""
    HISTORY = "history"
    """an imported loan of the lender's book: not a decision of the policy, never audited"""


class OutcomeSource(StrEnum):
    """Where a stored outcome came from (the ``outcomes.source`` column)."""

    CLIENT = "client"
    """POST .../feedback"""
    DEADLINE = "deadline"
    """a default invented at the outcome deadline (``deadline_action`` default)"""
    BULK = "bulk"
    """:meth:`service.db.store.Store.bulk_insert_labelled` (benchmarks)"""
    HISTORY = "history"
    """POST .../history, the lender's loan book"""


class PolicyMode(StrEnum):
    """Who lends: the policy (live) or the lender's incumbent, beside which it only watches."""

    LIVE = "live"
    """the policy's decisions are the lender's"""
    SHADOW = "shadow"
    """the incumbent's decisions (sent with each decide) are returned and stored as the
    lender's; the policy's own are stored beside them (``policy_accept``) and it learns from the
    outcomes of the incumbent's loans"""


class DeadlineAction(StrEnum):
    """What a decide does with accepted decisions past the policy's outcome deadline."""

    DROP = "drop"
    """mark them expired; they are never learnt"""
    DEFAULT = "default"
    """store and learn ``repaid=false``: an unpaid loan past its term is a default"""


class FeedbackStatus(StrEnum):
    """The answer for one accepted feedback item."""

    RECORDED = "recorded"
    DUPLICATE = "duplicate"


@dataclass(frozen=True)
class PolicySpec:
    """What a policy is created from (POST /v1/policies, the default policy, benchmarks).

    Exactly one of ``features`` (the input width) or ``schema`` (named fields, which give the
    width) is expected; the engine checks it. ``deadline_action`` defaults to drop when an
    ``outcome_deadline_seconds`` is given.
    """

    name: str
    algorithm: str
    params: dict[str, Any] = field(default_factory=dict)
    features: int | None = None
    schema: dict[str, Any] | None = None
    max_exploratory: int | None = None
    outcome_deadline_seconds: float | None = None
    deadline_action: DeadlineAction | None = None
    # the lending controls (docs/SERVICE.md, "Lending controls"), as validated JSON
    rules: list[dict[str, Any]] = field(default_factory=list)
    exploration_budget: dict[str, Any] | None = None
    mode: PolicyMode = PolicyMode.LIVE


@dataclass(frozen=True)
class PolicyRecord:
    """A stored policy: its specification as resolved (width, frozen schema), id and birth."""

    id: int
    name: str
    algorithm: str
    params: dict[str, Any]
    n_features: int
    schema: dict[str, Any] | None
    max_exploratory: int | None
    outcome_deadline_seconds: float | None
    deadline_action: DeadlineAction | None
    created_at: datetime
    rules: list[dict[str, Any]] = field(default_factory=list)
    exploration_budget: dict[str, Any] | None = None
    mode: PolicyMode = PolicyMode.LIVE


@dataclass(frozen=True)
class PolicyStats:
    """A policy's counts; imported history loans count only in ``history``."""

    decisions: int
    accepted: int
    exploratory: int
    outcomes: int
    repaid: int
    defaulted: int
    pending: int
    expired: int
    model_version: int
    history: int = 0  # imported loans (POST .../history): in no other count
    history_repaid: int = 0

    @property
    def reward(self) -> int:
        return self.repaid - self.defaulted


@dataclass(frozen=True)
class DecisionResult:
    """One applicant's decision, as returned to the client."""

    decision_id: str
    accept: bool
    p_base: float
    p_decide: float
    exploratory: bool
    pseudo_labelled: bool
    model_version: int
    rule: str | None = None  # the first hard rule the applicant failed (then never accepted)
    # for a rejection: why, as [{"field", "effect"}] (model) or [{"rule"}] (rule); [] if accepted
    reasons: list[dict[str, Any]] = field(default_factory=list)
    policy_accept: bool | None = None  # shadow mode: what the policy would have done


@dataclass(frozen=True)
class NewDecision:
    """A decision to store: what the client is told, the applicant as sent, and as encoded."""

    result: DecisionResult
    applicant: Any
    features: bytes


@dataclass(frozen=True)
class Checkpoint:
    """A policy's latest learned state and the last outcome id whose effect it contains."""

    state: bytes
    model_version: int
    last_outcome_id: int
    revision: int = 1  # the how-many-th checkpoint of the policy (0003)


@dataclass(frozen=True)
class SyncPoint:
    """What a policy's stored state has reached: its checkpoint's revision (0: none yet) and
    its highest outcome id (0: none). A live policy that has reached the same is up to date.
    ``mode`` (not compared) is the stored mode, which a process takes when it changed."""

    revision: int
    last_outcome_id: int
    mode: PolicyMode = field(default=PolicyMode.LIVE, compare=False)


@dataclass(frozen=True)
class Spent:
    """Exploratory accepts of an exploration budget's window: how many, and their expected loss
    (the sum of ``1 - p_base``)."""

    accepts: int
    expected_loss: float


@dataclass(frozen=True)
class GroupOutcomes:
    """A policy's decisions and outcomes for one value (or bucket) of a field."""

    value: str
    decisions: int
    accepted: int
    exploratory: int
    outcomes: int
    repaid: int

    @property
    def accept_rate(self) -> float:
        return self.accepted / self.decisions if self.decisions else 0.0

    @property
    def repay_rate(self) -> float | None:
        return self.repaid / self.outcomes if self.outcomes else None

    @property
    def reward(self) -> int:
        return 2 * self.repaid - self.outcomes


FOUR_FIFTHS = 0.8


def accept_rate_ratios(groups: list[GroupOutcomes]) -> list[float]:
    """Each group's accept rate over the highest group's (1 where no group accepts anyone);
    below :data:`FOUR_FIFTHS` is the four-fifths rule's flag of adverse impact."""
    best = max((g.accept_rate for g in groups), default=0.0)
    return [g.accept_rate / best if best else 1.0 for g in groups]


@dataclass(frozen=True)
class ShadowStats:
    """A shadow policy against the incumbent: agreement, and among the loans the incumbent
    granted (with an outcome), the repay rate of those the policy would have accepted and of
    those it would have rejected."""

    decisions: int
    agreed: int
    would_accept_outcomes: int
    would_accept_repaid: int
    would_reject_outcomes: int
    would_reject_repaid: int


@dataclass(frozen=True)
class OverdueDecisions:
    """Accepted decisions past the outcome deadline, oldest first."""

    ids: list[int]
    X: np.ndarray


@dataclass(frozen=True)
class DeadlineResolution:
    """What to do with overdue decisions in the decide transaction."""

    ids: list[int]
    action: DeadlineAction  # default: store repaid=false (source deadline); drop: mark expired
    learn_batch: str


@dataclass(frozen=True)
class LabelledRows:
    """A policy's training buffer as stored: in outcome-id order, with each row's learn batch
    (the rows one ``learn`` call took share it)."""

    outcome_ids: np.ndarray
    X: np.ndarray
    y: np.ndarray
    learn_batches: list[str]


@dataclass(frozen=True)
class OutcomeItem:
    """One reported outcome: the decision it is for, and whether the loan was repaid."""

    decision_id: str
    repaid: bool


@dataclass(frozen=True)
class StoredDecision:
    """What the outcome classification needs to know of a stored decision."""

    id: int
    policy_id: int
    state: DecisionState
    features: bytes
    expired_at: datetime | None = None
    repaid: bool | None = None  # its stored outcome, if any
    source: OutcomeSource | None = None  # and where that came from


@dataclass
class RecordedOutcomes:
    """The result of a feedback transaction."""

    statuses: list[FeedbackStatus]  # per item, in order
    # per policy id: the newly stored outcomes' features and labels, in outcome-id order
    learnt: dict[int, tuple[np.ndarray, np.ndarray]] = field(default_factory=dict)
    # per policy id in ``learnt``: its highest outcome id once they are stored
    last_outcome_ids: dict[int, int] = field(default_factory=dict)


@dataclass(frozen=True)
class HistoryLoan:
    """One loan of an imported loan book: the applicant as sent (schema policies; None for a
    vector applicant, which is its features), as encoded, and its outcome."""

    applicant: Any
    features: bytes
    repaid: bool
