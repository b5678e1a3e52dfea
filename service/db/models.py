"""The schema, as SQLAlchemy 2.0 typed ORM models: policies, decisions, outcomes, checkpoints.

``migrations/versions/`` (0001, then 0002, ...) makes exactly these tables; change both together.
"""

from __future__ import annotations

from datetime import UTC, datetime
from typing import Any

from sqlalchemy import (
    JSON,
    Boolean,
    DateTime,
    Float,
    ForeignKey,
    Index,
    Integer,
    LargeBinary,
    String,
    TypeDecorator,
)
from sqlalchemy.engine import Dialect
from sqlalchemy.orm import DeclarativeBase, Mapped, mapped_column

from service.core.clock import utcnow


class UTCDateTime(TypeDecorator[datetime]):
    """Aware UTC datetimes in Python, naive UTC in the database.

    SQLite has no time zones and PostgreSQL's ``timestamp`` has none either: storing naive UTC
    keeps comparisons (the outcome deadline) correct on both and the values sortable as text.
    """

    impl = DateTime
    cache_ok = True

    def process_bind_param(self, value: datetime | None, dialect: Dialect) -> datetime | None:
        if value is None:
            return None
        if value.tzinfo is None:
            raise ValueError("naive datetime given; use datetime.now(UTC)")
        return value.astimezone(UTC).replace(tzinfo=None)

    def process_result_value(self, value: datetime | None, dialect: Dialect) -> datetime | None:
        return None if value is None else value.replace(tzinfo=UTC)


class Base(DeclarativeBase):
    pass


class PolicyRow(Base):
    """A named policy: its algorithm, hyper-parameters, applicant schema and options."""

    __tablename__ = "policies"

    id: Mapped[int] = mapped_column(Integer, primary_key=True)
    name: Mapped[str] = mapped_column(String(64), unique=True)
    algorithm: Mapped[str] = mapped_column(String(32))
    params: Mapped[dict[str, Any]] = mapped_column(JSON)
    n_features: Mapped[int] = mapped_column(Integer)
    # {"fields": [...]} with each numeric field's frozen mean/std; None for a bare feature count.
    applicant_schema: Mapped[dict[str, Any] | None] = mapped_column("schema", JSON, nullable=True)
    max_exploratory: Mapped[int | None] = mapped_column(Integer, nullable=True)
    outcome_deadline_seconds: Mapped[float | None] = mapped_column(Float, nullable=True)
    deadline_action: Mapped[str | None] = mapped_column(String(16), nullable=True)
    created_at: Mapped[datetime] = mapped_column(UTCDateTime, default=utcnow)
    # the lending controls (0005): hard rules, the exploration budget, live or shadow
    rules: Mapped[list[dict[str, Any]]] = mapped_column(JSON, default=list, server_default="[]")
    exploration_budget: Mapped[dict[str, Any] | None] = mapped_column(JSON, nullable=True)
    mode: Mapped[str] = mapped_column(String(16), default="live", server_default="live")


class DecisionRow(Base):
    """One applicant's decision, as returned, with the applicant as sent and as encoded."""

    __tablename__ = "decisions"
    __table_args__ = (
        # the outcome deadline's query: a policy's pending decisions, oldest first
        Index("ix_decisions_policy_state_created", "policy_id", "state", "created_at"),
        # the dashboard's query: a policy's decisions grouped by decide batch (0002)
        Index("ix_decisions_policy_created", "policy_id", "created_at"),
        # a decide's idempotency key (0004)
        Index("ix_decisions_policy_request", "policy_id", "request_id"),
    )

    id: Mapped[int] = mapped_column(Integer, primary_key=True)
    public_id: Mapped[str] = mapped_column(String(32), unique=True)  # the API's decision_id
    policy_id: Mapped[int] = mapped_column(ForeignKey("policies.id"))
    accept: Mapped[bool] = mapped_column(Boolean)
    p_base: Mapped[float] = mapped_column(Float)
    p_decide: Mapped[float] = mapped_column(Float)
    exploratory: Mapped[bool] = mapped_column(Boolean)
    pseudo_labelled: Mapped[bool] = mapped_column(Boolean)
    model_version: Mapped[int] = mapped_column(Integer)
    applicant: Mapped[Any] = mapped_column(JSON, nullable=True)  # raw, as the client sent it
    features: Mapped[bytes] = mapped_column(LargeBinary)  # float32 little-endian, n_features
    # a service.domain.DecisionState: rejected, pending (accepted, no outcome yet), resolved,
    # expired (dropped at its deadline) or history (an imported loan)
    state: Mapped[str] = mapped_column(String(16))
    created_at: Mapped[datetime] = mapped_column(UTCDateTime)
    expired_at: Mapped[datetime | None] = mapped_column(UTCDateTime, nullable=True)
    # the client's idempotency key of the decide that made it (0004), if it gave one
    request_id: Mapped[str | None] = mapped_column(String(128), nullable=True)
    # (0005) the first hard rule it failed; why it was rejected; shadow mode: the policy's call
    rule: Mapped[str | None] = mapped_column(String(128), nullable=True)
    reasons: Mapped[list[dict[str, Any]] | None] = mapped_column(JSON, nullable=True)
    policy_accept: Mapped[bool | None] = mapped_column(Boolean, nullable=True)


class OutcomeRow(Base):
    """The outcome of an accepted decision. Its id orders the policy's training buffer."""

    __tablename__ = "outcomes"
    __table_args__ = (Index("ix_outcomes_policy_id", "policy_id", "id"),)

    id: Mapped[int] = mapped_column(Integer, primary_key=True)
    decision_id: Mapped[int] = mapped_column(ForeignKey("decisions.id"), unique=True)
    policy_id: Mapped[int] = mapped_column(ForeignKey("policies.id"))
    repaid: Mapped[bool] = mapped_column(Boolean)
    source: Mapped[str] = mapped_column(String(16))  # a service.domain.OutcomeSource
    # Outcomes learnt by one policy.learn call share this tag, so a restart replays the calls
    # with the same grouping (the UCB policies' design sums depend on it at rounding level).
    learn_batch: Mapped[str] = mapped_column(String(32))
    received_at: Mapped[datetime] = mapped_column(UTCDateTime)


class CheckpointRow(Base):
    """The latest learned state of a policy (one row per policy, replaced at each decide)."""

    __tablename__ = "checkpoints"

    policy_id: Mapped[int] = mapped_column(ForeignKey("policies.id"), primary_key=True)
    state: Mapped[bytes] = mapped_column(LargeBinary)  # torch.save(policy.state_dict())
    model_version: Mapped[int] = mapped_column(Integer)
    # The buffer rows whose effect the state includes: outcomes of the policy with id <= this.
    last_outcome_id: Mapped[int] = mapped_column(Integer)
    created_at: Mapped[datetime] = mapped_column(UTCDateTime)
    # The latency of the decide that wrote it, in seconds (0002; NULL before it).
    decide_seconds: Mapped[float | None] = mapped_column(Float, nullable=True)
    # How many checkpoints of the policy were written (0003): a process whose model was loaded
    # from an older one catches up before it trains (service.live).
    revision: Mapped[int] = mapped_column(Integer, default=0, server_default="0")


class CounterRow(Base):
    """A policy's counts, kept up to date by the transactions that change them (0003), so its
    stats cost one row read however many decisions it has. Imported loans count only in
    ``history``/``history_repaid``; ``outcomes``/``repaid`` are those of its decisions."""

    __tablename__ = "policy_counters"

    policy_id: Mapped[int] = mapped_column(ForeignKey("policies.id"), primary_key=True)
    decisions: Mapped[int] = mapped_column(Integer, default=0)
    accepted: Mapped[int] = mapped_column(Integer, default=0)
    exploratory: Mapped[int] = mapped_column(Integer, default=0)
    pending: Mapped[int] = mapped_column(Integer, default=0)
    expired: Mapped[int] = mapped_column(Integer, default=0)
    outcomes: Mapped[int] = mapped_column(Integer, default=0)
    repaid: Mapped[int] = mapped_column(Integer, default=0)
    history: Mapped[int] = mapped_column(Integer, default=0)
    history_repaid: Mapped[int] = mapped_column(Integer, default=0)
