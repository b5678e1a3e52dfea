"""THE persistence interface: every query and every commit of the service lives here.

The engine calls small methods that each run one transaction. Writers take SQLite's write lock at
BEGIN (see :mod:`service.db.session`), readers read a WAL snapshot. Nothing here knows HTTP or
the policies; errors that a client caused are raised as :mod:`service.core.errors`. The records
it takes and returns are the domain's (:mod:`service.domain`, re-exported here by name).
"""

from __future__ import annotations

import functools
import itertools
import logging
import uuid
from collections.abc import Callable, Iterator, Sequence
from contextlib import AbstractContextManager
from dataclasses import dataclass
from datetime import UTC, datetime, timedelta
from typing import Any, ParamSpec, TypeVar, cast

import numpy as np
from sqlalchemy import (
    Engine,
    Table,
    Update,
    bindparam,
    case,
    func,
    insert,
    select,
    text,
    update,
)
from sqlalchemy.exc import IntegrityError, OperationalError
from sqlalchemy.orm import Session

from service.core.clock import utcnow
from service.core.errors import Conflict, Problem, Unavailable
from service.db.locks import process_locks
from service.db.migrate import at_head
from service.db.models import CheckpointRow, CounterRow, DecisionRow, OutcomeRow, PolicyRow
from service.db.session import reader_sessions, writer_sessions
from service.domain import (
    Checkpoint,
    DeadlineAction,
    DeadlineResolution,
    DecisionResult,
    DecisionState,
    GroupOutcomes,
    HistoryLoan,
    LabelledRows,
    NewDecision,
    OutcomeItem,
    OutcomeSource,
    OverdueDecisions,
    PolicyMode,
    PolicyRecord,
    PolicySpec,
    PolicyStats,
    RecordedOutcomes,
    ShadowStats,
    Spent,
    StoredDecision,
    SyncPoint,
)
from service.outcomes import classify_outcomes

__all__ = [  # the domain records, still importable from here
    "Checkpoint",
    "DeadlineResolution",
    "DecisionResult",
    "HistoryLoan",
    "LabelledRows",
    "NewDecision",
    "OutcomeItem",
    "OverdueDecisions",
    "PolicyRecord",
    "PolicyStats",
    "RecordedOutcomes",
    "Store",
    "SyncPoint",
    "features_from_bytes",
    "features_to_bytes",
    "new_id",
]

log = logging.getLogger("service.store")
P = ParamSpec("P")
R = TypeVar("R")

# Rows per IN (...) list: well under every backend's bound-parameter limit.
_CHUNK = 500
# The decision state and outcome source of an imported loan book's rows (record_history).
HISTORY = DecisionState.HISTORY


def _chunks(items: Sequence[Any], size: int = _CHUNK) -> Iterator[Sequence[Any]]:
    for start in range(0, len(items), size):
        yield items[start : start + size]


def new_id() -> str:
    """A decision id or a learn-batch tag: 32 hex digits."""
    return uuid.uuid4().hex


def features_to_bytes(row: np.ndarray) -> bytes:
    return np.ascontiguousarray(row, dtype="<f4").tobytes()


def features_from_bytes(blobs: Sequence[bytes], n_features: int) -> np.ndarray:
    if not blobs:
        return np.zeros((0, n_features), np.float32)
    return np.frombuffer(b"".join(blobs), dtype="<f4").reshape(len(blobs), n_features).copy()


# The tables, for the Core statements of a decide's write (the ORM's bulk path and its loading
# of the old checkpoint row cost more than the statements themselves)
_DECISIONS = cast(Table, DecisionRow.__table__)
_CHECKPOINTS = cast(Table, CheckpointRow.__table__)
_COUNTERS = cast(Table, CounterRow.__table__)
_OUTCOMES = cast(Table, OutcomeRow.__table__)

# A policy's highest outcome id (0: none), built once: every write transaction reads it
_LAST_OUTCOME_ID = select(func.coalesce(func.max(_OUTCOMES.c.id), 0)).where(
    _OUTCOMES.c.policy_id == bindparam("policy_id")
)

# PostgreSQL's SQLSTATEs of a transaction it aborted to break a deadlock or a serialisation
# conflict: the transaction did nothing, and running it again is the documented remedy.
_TRANSIENT = {"40P01", "40001"}
_ATTEMPTS = 3


def _retried(write: Callable[P, R]) -> Callable[P, R]:
    """Run a writing transaction again (up to 3 times) if the database aborted it as a
    deadlock victim: all or nothing, so nothing of the failed try is left."""

    @functools.wraps(write)
    def run(*args: P.args, **kwargs: P.kwargs) -> R:
        for attempt in range(_ATTEMPTS):
            try:
                return write(*args, **kwargs)
            except OperationalError as error:
                code = getattr(error.orig, "sqlstate", None)
                if code not in _TRANSIENT or attempt == _ATTEMPTS - 1:
                    raise
                log.warning("%s: transaction aborted (%s), retrying", write.__name__, code)
        raise AssertionError("unreachable")

    return run


def _bump(session: Session, policy_id: int, **deltas: int) -> None:
    """Add ``deltas`` to the policy's counters (in the caller's transaction)."""
    changed = {name: delta for name, delta in deltas.items() if delta}
    if changed:
        session.execute(
            _bump_statement(tuple(sorted(changed))),
            {"counters_of": policy_id, **{f"add_{k}": v for k, v in changed.items()}},
        )


@functools.cache
def _bump_statement(names: tuple[str, ...]) -> Update:
    """``UPDATE counters SET name = name + :add_name, ...``, built once per set of counters."""
    return (
        update(_COUNTERS)
        .where(_COUNTERS.c.policy_id == bindparam("counters_of"))
        .values({name: _COUNTERS.c[name] + bindparam(f"add_{name}") for name in names})
    )


def _last_outcome_id(session: Session, policy_id: int) -> int:
    return int(session.scalar(_LAST_OUTCOME_ID, {"policy_id": policy_id}) or 0)


# What a policy's stored state has reached (mode, checkpoint revision, last outcome id), built
# once: it runs twice per decide, and building a statement costs more than running it.
_SYNC_POINT = (
    select(PolicyRow.mode, CheckpointRow.revision, _LAST_OUTCOME_ID.scalar_subquery())
    .outerjoin(CheckpointRow, CheckpointRow.policy_id == PolicyRow.id)
    .where(PolicyRow.id == bindparam("policy_id"))
)


def _sync_point(session: Session, policy_id: int) -> SyncPoint:
    """:meth:`Store.sync_point` in the caller's transaction, in one round trip."""
    mode, revision, last_outcome_id = session.execute(_SYNC_POINT, {"policy_id": policy_id}).one()
    return SyncPoint(revision or 0, int(last_outcome_id or 0), PolicyMode(mode))


def _policy_record(row: PolicyRow) -> PolicyRecord:
    return PolicyRecord(
        row.id,
        row.name,
        row.algorithm,
        dict(row.params),
        row.n_features,
        row.applicant_schema,
        row.max_exploratory,
        row.outcome_deadline_seconds,
        None if row.deadline_action is None else DeadlineAction(row.deadline_action),
        row.created_at,
        list(row.rules or []),
        row.exploration_budget,
        PolicyMode(row.mode),
    )


class Store:
    """The service's database, behind methods that each run one transaction.

    Parameters
    ----------
    engine
        From :func:`service.db.session.create_db_engine`; the schema must exist (migrations).
    """

    def __init__(self, engine: Engine):
        self.engine = engine
        self._write = writer_sessions(engine)
        self._read = reader_sessions(engine)
        self._locks = process_locks(engine)
        # One clock for every process on the database: PostgreSQL's own (replicas on several
        # machines may disagree by seconds, and a deadline compares times two of them took).
        # A SQLite file has one machine, whose clock is this process's.
        self.now: Callable[[], datetime] = (
            utcnow if engine.dialect.name == "sqlite" else self._database_now
        )

    def _database_now(self) -> datetime:
        """The database server's current time, aware UTC (``clock_timestamp()``: the time of
        the call, not of the transaction's start)."""
        with self._read() as session:
            return self._now_in(session)

    def _now_in(self, session: Session) -> datetime:
        """:attr:`now`, read in the caller's transaction."""
        if self.engine.dialect.name == "sqlite":
            return utcnow()
        return cast(datetime, session.scalar(text("SELECT clock_timestamp()"))).astimezone(UTC)

    # -- serialisation across processes ----------------------------------------------------------
    def holding(self, policy_ids: Sequence[int]) -> AbstractContextManager[None]:
        """Hold the policies' locks, shared by every process on this database, for the block
        (:mod:`service.db.locks`); take them in policy-id order."""
        return self._locks.hold(policy_ids)

    def sync_point(self, policy_id: int) -> SyncPoint:
        """The revision of the policy's checkpoint (0: none), its highest outcome id, its mode."""
        with self._read() as session:  # one round trip: it runs before every request
            return _sync_point(session, policy_id)

    def set_mode(self, policy_id: int, mode: PolicyMode) -> None:
        with self._write.begin() as session:
            session.execute(update(PolicyRow).where(PolicyRow.id == policy_id).values(mode=mode))

    # -- health ----------------------------------------------------------------------------------
    def ping(self) -> None:
        with self._read() as session:
            session.execute(text("SELECT 1"))

    def schema_current(self) -> bool:
        """Whether the schema is at the latest migration."""
        return at_head(self.engine)

    # -- policies --------------------------------------------------------------------------------
    def create_policy(self, spec: PolicySpec, n_features: int) -> PolicyRecord:
        """Insert a policy of input width ``n_features`` (the engine has validated ``spec``); a
        taken name raises :class:`Conflict` naming ``body.name``."""
        name = spec.name
        row = PolicyRow(
            name=name,
            algorithm=spec.algorithm,
            params=spec.params,
            n_features=n_features,
            applicant_schema=spec.schema,
            max_exploratory=spec.max_exploratory,
            outcome_deadline_seconds=spec.outcome_deadline_seconds,
            deadline_action=spec.deadline_action,
            created_at=self.now(),
            rules=spec.rules,
            exploration_budget=spec.exploration_budget,
            mode=spec.mode,
        )
        try:
            with self._write.begin() as session:
                taken = session.scalar(select(PolicyRow.id).where(PolicyRow.name == name))
                if taken is not None:
                    raise _name_taken(name)
                session.add(row)
                session.flush()
                session.add(CounterRow(policy_id=row.id))
                return _policy_record(row)
        except IntegrityError:  # a racing creator on another backend: same answer
            raise _name_taken(name) from None

    def get_policy(self, name: str) -> PolicyRecord | None:
        with self._read() as session:
            row = session.scalar(select(PolicyRow).where(PolicyRow.name == name))
            return None if row is None else _policy_record(row)

    def list_policies(self, after: int = 0, limit: int | None = None) -> list[PolicyRecord]:
        """Policies in id order: those with an id above ``after``, at most ``limit``."""
        with self._read() as session:
            query = select(PolicyRow).where(PolicyRow.id > after).order_by(PolicyRow.id)
            rows = session.scalars(query.limit(limit)).all()
            return [_policy_record(row) for row in rows]

    def count_policies(self) -> int:
        with self._read() as session:
            return int(session.scalar(select(func.count()).select_from(PolicyRow)) or 0)

    def pending_by_policy(self) -> dict[str, int]:
        """Every policy's accepted decisions awaiting an outcome, by name (one query over the
        counters: the same figure whichever process asks)."""
        with self._read() as session:
            rows = session.execute(
                select(PolicyRow.name, CounterRow.pending).join(
                    CounterRow, CounterRow.policy_id == PolicyRow.id
                )
            ).all()
        return {name: int(pending) for name, pending in rows}

    def policy_stats(self, policy_id: int) -> PolicyStats:
        """The policy's counts (one row: kept by the writing transactions); imported history
        loans count only in ``history``."""
        with self._read() as session:
            row = session.execute(
                select(CounterRow, CheckpointRow.model_version)
                .outerjoin(CheckpointRow, CheckpointRow.policy_id == CounterRow.policy_id)
                .where(CounterRow.policy_id == policy_id)
            ).one()
        counters, version = row
        return PolicyStats(
            decisions=counters.decisions,
            accepted=counters.accepted,
            exploratory=counters.exploratory,
            outcomes=counters.outcomes,
            repaid=counters.repaid,
            defaulted=counters.outcomes - counters.repaid,
            pending=counters.pending,
            expired=counters.expired,
            model_version=version or 0,
            history=counters.history,
            history_repaid=counters.history_repaid,
        )

    def recount_stats(self, policy_id: int) -> PolicyStats:
        """:meth:`policy_stats` counted from the rows (a full scan of the policy's decisions and
        outcomes): what the counters must always equal; for audits and tests."""
        state = DecisionRow.state
        with self._read() as session:
            n, accepted, exploratory, pending, expired = session.execute(
                select(
                    func.count(),
                    func.coalesce(func.sum(case((DecisionRow.accept, 1), else_=0)), 0),
                    func.coalesce(func.sum(case((DecisionRow.exploratory, 1), else_=0)), 0),
                    func.coalesce(func.sum(case((state == DecisionState.PENDING, 1), else_=0)), 0),
                    func.coalesce(func.sum(case((state == DecisionState.EXPIRED, 1), else_=0)), 0),
                ).where(DecisionRow.policy_id == policy_id, state != DecisionState.HISTORY)
            ).one()
            is_history = OutcomeRow.source == OutcomeSource.HISTORY
            outcomes, repaid, history, history_repaid = session.execute(
                select(
                    func.coalesce(func.sum(case((is_history, 0), else_=1)), 0),
                    func.coalesce(
                        func.sum(case((is_history, 0), (OutcomeRow.repaid, 1), else_=0)), 0
                    ),
                    func.coalesce(func.sum(case((is_history, 1), else_=0)), 0),
                    func.coalesce(func.sum(case((is_history & OutcomeRow.repaid, 1), else_=0)), 0),
                ).where(OutcomeRow.policy_id == policy_id)
            ).one()
            outcomes = int(outcomes)
            version = session.scalar(
                select(CheckpointRow.model_version).where(CheckpointRow.policy_id == policy_id)
            )
        return PolicyStats(
            decisions=n,
            accepted=int(accepted),
            exploratory=int(exploratory),
            outcomes=outcomes,
            repaid=int(repaid),
            defaulted=outcomes - int(repaid),
            pending=int(pending),
            expired=int(expired),
            model_version=version or 0,
            history=int(history),
            history_repaid=int(history_repaid),
        )

    # -- the learned state -----------------------------------------------------------------------
    def latest_checkpoint(self, policy_id: int) -> Checkpoint | None:
        with self._read() as session:
            row = session.get(CheckpointRow, policy_id)
            return (
                None
                if row is None
                else Checkpoint(row.state, row.model_version, row.last_outcome_id, row.revision)
            )

    def labelled_rows(self, policy_id: int, n_features: int, after: int = 0) -> LabelledRows:
        """The outcomes of the policy with an id above ``after`` (0: all), with their
        decisions' features, in outcome-id order."""
        with self._read() as session:
            rows = session.execute(
                select(
                    OutcomeRow.id, OutcomeRow.repaid, OutcomeRow.learn_batch, DecisionRow.features
                )
                .join(DecisionRow, DecisionRow.id == OutcomeRow.decision_id)
                .where(OutcomeRow.policy_id == policy_id, OutcomeRow.id > after)
                .order_by(OutcomeRow.id)
            ).all()
        ids = np.fromiter((r[0] for r in rows), dtype=np.int64, count=len(rows))
        y = np.fromiter((r[1] for r in rows), dtype=np.float32, count=len(rows))
        X = features_from_bytes([r[3] for r in rows], n_features)
        return LabelledRows(ids, X, y, [r[2] for r in rows])

    # -- decide ----------------------------------------------------------------------------------
    def overdue_decisions(
        self, policy_id: int, cutoff: datetime, n_features: int
    ) -> OverdueDecisions:
        """Pending (accepted, no outcome) decisions made at or before ``cutoff``, oldest first."""
        with self._read() as session:
            rows = session.execute(
                select(DecisionRow.id, DecisionRow.features)
                .where(
                    DecisionRow.policy_id == policy_id,
                    DecisionRow.state == DecisionState.PENDING,
                    DecisionRow.created_at <= cutoff,
                )
                .order_by(DecisionRow.created_at, DecisionRow.id)
            ).all()
        return OverdueDecisions(
            [r[0] for r in rows], features_from_bytes([r[1] for r in rows], n_features)
        )

    @_retried
    def record_decisions(
        self,
        policy_id: int,
        decisions: Sequence[NewDecision],
        checkpoint_state: bytes,
        model_version: int,
        deadline: DeadlineResolution | None = None,
        frozen_schema: dict[str, Any] | None = None,
        now: datetime | None = None,
        decide_seconds: float | None = None,
        request_id: str | None = None,
        expected: SyncPoint | None = None,
    ) -> SyncPoint:
        """Store a decided batch in ONE transaction, committed on return; returns the new
        checkpoint's revision and last outcome id.

        In it: the overdue decisions resolved first (their outcome ids come before the
        checkpoint's), the decisions, the policy's new checkpoint (replacing the old one, with the
        last outcome id it includes, the next revision, and ``decide_seconds``, the decide's
        latency so far, for the dashboard), the applicant statistics if they were just frozen,
        and the counters. The caller holds the policy's lock (:meth:`holding`) and its model has
        learnt every outcome stored so far: ``expected``, what it reached, is checked against
        what is stored (a fence should the lock have been lost, e.g. its connection dropped),
        and a mismatch stores nothing (:func:`_moved_on`).
        """
        now = now or self.now()
        with self._write.begin() as session:
            stored = _sync_point(session, policy_id)
            if expected is not None and stored != expected:
                raise _moved_on()
            if deadline is not None and deadline.ids:
                self._resolve_overdue(session, policy_id, deadline, now)
            # Core inserts and updates: the ORM's bulk path and loading the old checkpoint (its
            # state blob included) were most of a decide's write (bench/bench_service.py)
            session.execute(
                insert(_DECISIONS),
                [
                    {
                        "public_id": d.result.decision_id,
                        "policy_id": policy_id,
                        **{k: v for k, v in vars(d.result).items() if k != "decision_id"},
                        "applicant": d.applicant,
                        "features": d.features,
                        "state": DecisionState.PENDING
                        if d.result.accept
                        else DecisionState.REJECTED,
                        "created_at": now,
                        "request_id": request_id,
                    }
                    for d in decisions
                ],
            )
            accepted = sum(d.result.accept for d in decisions)
            _bump(
                session,
                policy_id,
                decisions=len(decisions),
                accepted=accepted,
                exploratory=sum(d.result.exploratory for d in decisions),
                pending=accepted,
            )
            # Every outcome of this policy committed so far has been learnt: the engine holds the
            # policy's lock (in-process and across processes) and caught up before training.
            # Resolving overdue loans as defaults just added outcomes; otherwise it is the same.
            last_outcome_id = (
                _last_outcome_id(session, policy_id)
                if deadline is not None and deadline.ids
                else stored.last_outcome_id
            )
            revision = stored.revision + 1
            checkpoint = {
                "state": checkpoint_state,
                "model_version": model_version,
                "last_outcome_id": last_outcome_id,
                "created_at": now,
                "decide_seconds": decide_seconds,
                "revision": revision,
            }
            if stored.revision == 0:
                session.execute(insert(_CHECKPOINTS).values(policy_id=policy_id, **checkpoint))
            else:
                session.execute(
                    update(_CHECKPOINTS)
                    .where(CheckpointRow.policy_id == policy_id)
                    .values(**checkpoint)
                )
            if frozen_schema is not None:
                session.execute(
                    update(PolicyRow)
                    .where(PolicyRow.id == policy_id)
                    .values(applicant_schema=frozen_schema)
                )
        return SyncPoint(revision, last_outcome_id)

    def decisions_of_request(
        self, policy_id: int, request_id: str
    ) -> list[tuple[DecisionResult, bytes]]:
        """The decisions a decide with this idempotency key stored (in the applicants' order),
        each with its features; empty if there was none."""
        with self._read() as session:
            rows = session.execute(
                select(DecisionRow)
                .where(DecisionRow.policy_id == policy_id, DecisionRow.request_id == request_id)
                .order_by(DecisionRow.id)
            ).scalars()
            return [
                (
                    DecisionResult(
                        row.public_id,
                        row.accept,
                        row.p_base,
                        row.p_decide,
                        row.exploratory,
                        row.pseudo_labelled,
                        row.model_version,
                        row.rule,
                        list(row.reasons or []),
                        row.policy_accept,
                    ),
                    row.features,
                )
                for row in rows
            ]

    @staticmethod
    def _resolve_overdue(
        session: Session, policy_id: int, deadline: DeadlineResolution, now: datetime
    ) -> None:
        default = deadline.action == DeadlineAction.DEFAULT
        state = DecisionState.RESOLVED if default else DecisionState.EXPIRED
        changed = 0
        for chunk in _chunks(deadline.ids):
            values: dict[str, Any] = {"state": state}
            if not default:
                values["expired_at"] = now
            result = session.execute(
                update(DecisionRow)
                .where(DecisionRow.id.in_(chunk), DecisionRow.state == DecisionState.PENDING)
                .values(**values)
            )
            changed += result.rowcount  # type: ignore[attr-defined]  # a CursorResult at run time
        if changed != len(deadline.ids):  # the policy's lock makes this impossible
            raise RuntimeError("overdue decisions changed under the policy lock")
        n = len(deadline.ids)
        _bump(session, policy_id, pending=-n, **({"outcomes": n} if default else {"expired": n}))
        if default:
            session.execute(
                insert(OutcomeRow),
                [
                    {
                        "decision_id": decision_id,
                        "policy_id": policy_id,
                        "repaid": False,
                        "source": OutcomeSource.DEADLINE,
                        "learn_batch": deadline.learn_batch,
                        "received_at": now,
                    }
                    for decision_id in deadline.ids
                ],
            )

    # -- feedback --------------------------------------------------------------------------------
    def decision_policies(self, public_ids: Sequence[str]) -> dict[str, int]:
        """The policy id of each known decision among ``public_ids`` (unknown ones left out)."""
        found: dict[str, int] = {}
        unique = list(dict.fromkeys(public_ids))
        with self._read() as session:
            for chunk in _chunks(unique):
                for public_id, policy_id in session.execute(
                    select(DecisionRow.public_id, DecisionRow.policy_id).where(
                        DecisionRow.public_id.in_(chunk)
                    )
                ):
                    found[public_id] = policy_id
        return found

    @_retried
    def record_outcomes(
        self,
        items: Sequence[OutcomeItem],
        n_features: dict[int, int],
        only_policy: int | None = None,
        now: datetime | None = None,
        expected: dict[int, int] | None = None,
    ) -> RecordedOutcomes:
        """Classify every item (:func:`service.outcomes.classify_outcomes`), then store the new
        outcomes, all in ONE transaction.

        Refused whole (nothing stored) if any item is unknown (or, with ``only_policy``, belongs
        to another policy): :class:`NotFound`; or is a rejected decision, a decision dropped at
        its deadline, or contradicts a stored outcome or an earlier item: :class:`Conflict`.
        ``n_features`` gives the width of each policy whose decisions may take outcomes (the
        policies the engine holds); a new outcome of any other policy is a bug of the caller.
        """
        with self._write.begin() as session:
            # the stamp read in this transaction: no connection of its own for a feedback
            now = now or self._now_in(session)
            known: dict[str, StoredDecision] = {}
            unique = list(dict.fromkeys(item.decision_id for item in items))
            for chunk in _chunks(unique):
                for found in session.execute(
                    select(
                        DecisionRow.public_id,
                        DecisionRow.id,
                        DecisionRow.policy_id,
                        DecisionRow.state,
                        DecisionRow.features,
                        DecisionRow.expired_at,
                        OutcomeRow.repaid,
                        OutcomeRow.source,
                    )
                    .outerjoin(OutcomeRow, OutcomeRow.decision_id == DecisionRow.id)
                    .where(DecisionRow.public_id.in_(chunk))
                ):
                    known[found.public_id] = StoredDecision(
                        found.id,
                        found.policy_id,
                        DecisionState(found.state),
                        found.features,
                        found.expired_at,
                        found.repaid,
                        None if found.source is None else OutcomeSource(found.source),
                    )
            classified = classify_outcomes(items, known, only_policy)
            new = classified.new
            result = RecordedOutcomes(classified.statuses)
            if not new:
                return result
            if any(row.policy_id not in n_features for row, _ in new):
                # rolled back: a decision of a policy the engine does not hold takes no outcome
                raise RuntimeError("an outcome for a policy that is not held")
            batches = {row.policy_id: new_id() for row, _ in new}
            # the fence (see record_decisions): each policy's last outcome id as its copy has it
            if expected is not None and any(
                _last_outcome_id(session, pid) != expected[pid] for pid in sorted(batches)
            ):
                raise _moved_on()
            session.execute(
                insert(_OUTCOMES),
                [
                    {
                        "decision_id": row.id,
                        "policy_id": row.policy_id,
                        "repaid": repaid,
                        "source": OutcomeSource.CLIENT,
                        "learn_batch": batches[row.policy_id],
                        "received_at": now,
                    }
                    for row, repaid in new
                ],
            )
            ids = [row.id for row, _ in new]
            for chunk in _chunks(ids):
                session.execute(
                    update(_DECISIONS)
                    .where(_DECISIONS.c.id.in_(chunk))
                    .values(state=DecisionState.RESOLVED)
                )
            for policy_id in sorted(batches):  # one row-lock order for every transaction
                labels = [repaid for row, repaid in new if row.policy_id == policy_id]
                # only pending decisions take an outcome (classify_outcomes)
                _bump(
                    session,
                    policy_id,
                    outcomes=len(labels),
                    repaid=sum(labels),
                    pending=-len(labels),
                )
                result.last_outcome_ids[policy_id] = _last_outcome_id(session, policy_id)
        for policy_id in batches:
            mine = [(row, repaid) for row, repaid in new if row.policy_id == policy_id]
            X = features_from_bytes([row.features for row, _ in mine], n_features[policy_id])
            y = np.array([repaid for _, repaid in mine], dtype=np.float32)
            result.learnt[policy_id] = (X, y)
        return result

    def bulk_insert_labelled(self, policy_id: int, X: np.ndarray, y: np.ndarray) -> str:
        """Store labelled rows as accepted decisions with outcomes (source bulk), in one
        transaction; for benchmarks. Returns their learn-batch tag.

        A running engine does not see them: load them before a server touches the policy (it
        then rebuilds its buffer from them, as after a restart).
        """
        X = np.ascontiguousarray(X, dtype="<f4")
        y = np.asarray(y).reshape(-1)
        if X.ndim != 2 or len(X) != len(y):
            raise ValueError("X must be (n, d) and y (n,)")
        batch = new_id()
        loans = [
            HistoryLoan(None, row.tobytes(), bool(label))
            for row, label in zip(X, y.tolist(), strict=True)
        ]
        with self._write.begin() as session:
            self._insert_labelled(
                session,
                policy_id,
                loans,
                DecisionState.RESOLVED,
                OutcomeSource.BULK,
                batch,
                self.now(),
            )
            _bump(
                session,
                policy_id,
                decisions=len(loans),
                accepted=len(loans),
                outcomes=len(loans),
                repaid=sum(loan.repaid for loan in loans),
            )
        return batch

    @_retried
    def record_history(
        self,
        policy_id: int,
        loans: Sequence[HistoryLoan],
        frozen_schema: dict[str, Any] | None = None,
        now: datetime | None = None,
        expected_last_outcome_id: int | None = None,
    ) -> int:
        """Store an imported loan book in ONE transaction; returns the policy's highest outcome
        id after it (the caller holds the policy's lock; ``expected_last_outcome_id`` fences it
        as in :meth:`record_decisions`).

        Each loan is a decision row in state ``history`` (not the policy's decision: left out of
        its decision counts, never pending, never audited) with an outcome of source
        ``history``. The outcome ids put the loans in the policy's buffer in import order,
        between the outcomes before and after them, and the next checkpoint covers them: a
        restart replays them exactly like outcomes. ``frozen_schema``: the applicant statistics,
        if this import was the policy's first batch of applicants.
        """
        batch, now = new_id(), now or self.now()
        with self._write.begin() as session:
            last = expected_last_outcome_id
            if last is not None and _last_outcome_id(session, policy_id) != last:
                raise _moved_on()
            self._insert_labelled(
                session,
                policy_id,
                loans,
                DecisionState.HISTORY,
                OutcomeSource.HISTORY,
                batch,
                now,
            )
            _bump(
                session,
                policy_id,
                history=len(loans),
                history_repaid=sum(loan.repaid for loan in loans),
            )
            if frozen_schema is not None:
                session.execute(
                    update(PolicyRow)
                    .where(PolicyRow.id == policy_id)
                    .values(applicant_schema=frozen_schema)
                )
            return _last_outcome_id(session, policy_id)

    @staticmethod
    def _insert_labelled(
        session: Session,
        policy_id: int,
        loans: Sequence[HistoryLoan],
        state: DecisionState,
        source: OutcomeSource,
        batch: str,
        now: datetime,
    ) -> None:
        """Labelled rows as decisions in ``state`` with outcomes from ``source``, in order."""
        for start in range(0, len(loans), 5000):
            block = loans[start : start + 5000]
            decision_ids = session.scalars(
                insert(DecisionRow).returning(DecisionRow.id, sort_by_parameter_order=True),
                [
                    {
                        "public_id": new_id(),
                        "policy_id": policy_id,
                        "accept": True,
                        "p_base": 0.5,
                        "p_decide": 0.5,
                        "exploratory": False,
                        "pseudo_labelled": False,
                        "model_version": 0,
                        "applicant": loan.applicant,
                        "features": loan.features,
                        "state": state,
                        "created_at": now,
                    }
                    for loan in block
                ],
            ).all()
            session.execute(
                insert(OutcomeRow),
                [
                    {
                        "decision_id": decision_id,
                        "policy_id": policy_id,
                        "repaid": loan.repaid,
                        "source": source,
                        "learn_batch": batch,
                        "received_at": now,
                    }
                    for decision_id, loan in zip(decision_ids, block, strict=True)
                ],
            )

    # -- lending controls ------------------------------------------------------------------------
    def exploration_spent(self, policy_id: int, batches: int) -> Spent:
        """Exploratory accepts of the policy's last ``batches`` decides, and their expected loss
        (the sum of 1 - p_base)."""
        if batches <= 0:
            return Spent(0, 0.0)
        created = DecisionRow.created_at
        recent = (
            select(created)
            .where(DecisionRow.policy_id == policy_id, DecisionRow.state != HISTORY)
            .group_by(created)
            .order_by(created.desc())
            .limit(batches)
            .subquery()
        )
        with self._read() as session:
            count, loss = session.execute(
                select(func.count(), func.coalesce(func.sum(1.0 - DecisionRow.p_base), 0.0)).where(
                    DecisionRow.policy_id == policy_id,
                    DecisionRow.accept,
                    DecisionRow.exploratory,
                    created.in_(select(recent.c.created_at)),
                )
            ).one()
        return Spent(int(count), float(loss))

    def group_outcomes(
        self, policy_id: int, field: str, numeric: bool, edges: Sequence[float] | None = None
    ) -> list[GroupOutcomes]:
        """The policy's decisions (imported loans left out) grouped by the applicant's value of
        ``field``, summed in the database; a numeric field by buckets ``[e_i, e_i+1)`` of
        ``edges`` (10 of equal width over the values seen if None)."""
        raw = DecisionRow.applicant[field]
        where = (DecisionRow.policy_id == policy_id, DecisionRow.state != HISTORY)
        labels: list[str] = []
        if numeric:
            value = raw.as_float()
            if edges is None:
                with self._read() as session:
                    low, high = session.execute(
                        select(func.min(value), func.max(value)).where(*where)
                    ).one()
                if low is None:
                    return []
                width = (float(high) - float(low)) / 10 or 1.0
                edges = [float(low) + width * k for k in range(1, 10)]
            bounds = [float("-inf"), *edges, float("inf")]
            labels = [f"[{a:.15g}, {b:.15g})" for a, b in itertools.pairwise(bounds)]
            key: Any = case(*((value < edge, k) for k, edge in enumerate(edges)), else_=len(edges))
        else:
            key = raw.as_string()
        ones = lambda condition: func.coalesce(func.sum(case((condition, 1), else_=0)), 0)  # noqa: E731
        query = (
            select(
                key.label("key"),
                func.count(),
                ones(DecisionRow.accept),
                ones(DecisionRow.accept & DecisionRow.exploratory),
                ones(OutcomeRow.id.is_not(None)),
                ones(OutcomeRow.repaid.is_(True)),
            )
            .outerjoin(OutcomeRow, OutcomeRow.decision_id == DecisionRow.id)
            .where(*where)
            .group_by(key)
            .order_by(key)
        )
        with self._read() as session:
            rows = session.execute(query).all()
        return [
            GroupOutcomes(
                labels[int(k)] if numeric else str(k), int(n), int(a), int(e), int(o), int(r)
            )
            for k, n, a, e, o, r in rows
        ]

    def shadow_stats(self, policy_id: int) -> ShadowStats:
        """The policy's shadow decisions against the incumbent's (a scan of its decisions)."""
        would = DecisionRow.policy_accept
        has_outcome = OutcomeRow.id.is_not(None)
        ones = lambda condition: func.coalesce(func.sum(case((condition, 1), else_=0)), 0)  # noqa: E731
        with self._read() as session:
            row = session.execute(
                select(
                    func.count(),
                    ones(would == DecisionRow.accept),
                    ones(would.is_(True) & has_outcome),
                    ones(would.is_(True) & OutcomeRow.repaid.is_(True)),
                    ones(would.is_(False) & has_outcome),
                    ones(would.is_(False) & OutcomeRow.repaid.is_(True)),
                )
                .outerjoin(OutcomeRow, OutcomeRow.decision_id == DecisionRow.id)
                .where(DecisionRow.policy_id == policy_id, would.is_not(None))
            ).one()
        return ShadowStats(*(int(v) for v in row))

    # -- audit -----------------------------------------------------------------------------------
    def get_decision(self, public_id: str) -> dict[str, Any] | None:
        """The audit record of one decision (features decoded), or None."""
        with self._read() as session:
            found = session.execute(
                select(DecisionRow, PolicyRow.name, PolicyRow.n_features, OutcomeRow)
                .join(PolicyRow, PolicyRow.id == DecisionRow.policy_id)
                .outerjoin(OutcomeRow, OutcomeRow.decision_id == DecisionRow.id)
                .where(
                    DecisionRow.public_id == public_id, DecisionRow.state != DecisionState.HISTORY
                )
            ).first()
        if found is None:
            return None
        decision, policy_name, n_features, outcome = found
        features = features_from_bytes([decision.features], n_features)[0].tolist()
        return {
            "decision_id": decision.public_id,
            "policy": policy_name,
            # vector applicants are stored once, as their features (see engine.decide)
            "applicant": features if decision.applicant is None else decision.applicant,
            "features": features,
            "accept": decision.accept,
            "p_base": decision.p_base,
            "p_decide": decision.p_decide,
            "exploratory": decision.exploratory,
            "pseudo_labelled": decision.pseudo_labelled,
            "model_version": decision.model_version,
            "rule": decision.rule,
            "reasons": list(decision.reasons or []),
            "policy_accept": decision.policy_accept,
            "state": decision.state,
            "created_at": decision.created_at,
            "expired_at": decision.expired_at,
            "outcome": None
            if outcome is None
            else {
                "repaid": outcome.repaid,
                "source": outcome.source,
                "received_at": outcome.received_at,
            },
        }

    # -- dashboard (read only) -------------------------------------------------------------------
    def batch_series(self, policy_id: int, points: int) -> BatchSeries:
        """The policy's decide batches, aggregated in the database into at most ``points``
        buckets of consecutive batches (equal sizes, give or take one), oldest first.

        A decide batch is the decisions one decide request stored: they share their
        ``created_at`` (:meth:`record_decisions`). Imported history loans are left out (they are
        not decisions); bulk-loaded rows form one batch. Per bucket: the decisions, accepts,
        exploratory accepts, pseudo-labels and pseudo-labelled accepts, the states of its
        accepted decisions (outcome received, pending, expired), the outcomes received for its
        decisions (repaid, defaulted) and the highest model version.
        """
        if points < 1:
            raise ValueError("points must be >= 1")
        accept = DecisionRow.accept
        ones = lambda condition: func.coalesce(func.sum(case((condition, 1), else_=0)), 0)  # noqa: E731
        per_batch = (
            select(
                DecisionRow.created_at.label("at"),
                func.count().label("n"),
                ones(accept).label("accepted"),
                ones(DecisionRow.exploratory).label("exploratory"),
                ones(DecisionRow.pseudo_labelled).label("pseudo"),
                ones(DecisionRow.pseudo_labelled & accept).label("pseudo_accepted"),
                ones(DecisionRow.state == DecisionState.RESOLVED).label("resolved"),
                ones(DecisionRow.state == DecisionState.PENDING).label("pending"),
                ones(DecisionRow.state == DecisionState.EXPIRED).label("expired"),
                ones(OutcomeRow.repaid.is_(True)).label("repaid"),
                ones(OutcomeRow.repaid.is_(False)).label("defaulted"),
                func.max(DecisionRow.model_version).label("version"),
            )
            .outerjoin(OutcomeRow, OutcomeRow.decision_id == DecisionRow.id)
            .where(DecisionRow.policy_id == policy_id, DecisionRow.state != HISTORY)
            .group_by(DecisionRow.created_at)
            .subquery()
        )
        numbered = select(
            per_batch,
            (func.row_number().over(order_by=per_batch.c.at) - 1).label("i"),
            func.count().over().label("total"),
        ).subquery()
        c = numbered.c
        bucket = ((c.i * points) // c.total).label("bucket")
        query = (
            select(
                func.min(c.i) + 1,
                func.max(c.i) + 1,
                func.max(c.at),
                func.sum(c.n),
                func.sum(c.accepted),
                func.sum(c.exploratory),
                func.sum(c.pseudo),
                func.sum(c.pseudo_accepted),
                func.sum(c.resolved),
                func.sum(c.pending),
                func.sum(c.expired),
                func.sum(c.repaid),
                func.sum(c.defaulted),
                func.max(c.version),
                func.max(c.total),
            )
            .group_by(bucket)
            .order_by(bucket)
        )
        with self._read() as session:
            rows = session.execute(query).all()
        total = int(rows[0][-1]) if rows else 0
        buckets = []
        for row in rows:
            first, last, last_at, *counts = row[:-1]
            decisions, accepted, exploratory, pseudo, pseudo_accepted, *rest = map(int, counts)
            resolved, pending, expired, repaid, defaulted, version = rest
            buckets.append(
                BatchBucket(
                    int(first),
                    int(last),
                    last_at,
                    decisions,
                    accepted,
                    exploratory,
                    pseudo,
                    pseudo_accepted,
                    resolved,
                    pending,
                    expired,
                    repaid,
                    defaulted,
                    version,
                )
            )
        return BatchSeries(batches=total, buckets=buckets)

    def pending_by_age(
        self, policy_id: int, edges_seconds: Sequence[float], now: datetime | None = None
    ) -> list[int]:
        """How many accepted decisions await their outcome, by age: ``len(edges) + 1`` counts,
        younger than ``edges[0]``, between consecutive edges (ascending), older than the last."""
        now = now or self.now()
        cutoffs = [now - timedelta(seconds=edge) for edge in edges_seconds]
        created = DecisionRow.created_at
        columns = [func.coalesce(func.sum(case((created > cutoffs[0], 1), else_=0)), 0)]
        for younger, older in itertools.pairwise(cutoffs):
            in_band = (created <= younger) & (created > older)
            columns.append(func.coalesce(func.sum(case((in_band, 1), else_=0)), 0))
        columns.append(func.coalesce(func.sum(case((created <= cutoffs[-1], 1), else_=0)), 0))
        with self._read() as session:
            counts = session.execute(
                select(*columns).where(
                    DecisionRow.policy_id == policy_id,
                    DecisionRow.state == DecisionState.PENDING,
                )
            ).one()
        return [int(n) for n in counts]

    def last_decide(self, policy_id: int) -> LastDecide | None:
        """When the policy last decided, with which model version, and how long it took."""
        with self._read() as session:
            row = session.execute(
                select(
                    CheckpointRow.created_at,
                    CheckpointRow.model_version,
                    CheckpointRow.decide_seconds,
                ).where(CheckpointRow.policy_id == policy_id)
            ).first()
        return None if row is None else LastDecide(row[0], int(row[1]), row[2])


def _moved_on() -> Unavailable:
    """Another process changed the policy while this one believed it held its lock: nothing is
    stored, the caller drops its copy, and the client may retry (with its request_id)."""
    return Unavailable(
        Problem(
            ("path", "name"),
            "the policy changed in another process meanwhile; nothing was stored, retry",
            "policy_moved",
        )
    )


def _name_taken(name: str) -> Conflict:
    return Conflict(
        Problem(("body", "name"), f"a policy named {name!r} already exists", "already_exists")
    )


@dataclass(frozen=True)
class BatchBucket:
    """Consecutive decide batches ``first``..``last`` (1-based) of a policy, summed."""

    first: int
    last: int
    last_at: datetime
    decisions: int
    accepted: int
    exploratory: int
    pseudo_labelled: int
    pseudo_accepted: int
    resolved: int  # accepted decisions of these batches whose outcome was received
    pending: int
    expired: int
    repaid: int  # outcomes received for these batches' decisions
    defaulted: int
    model_version: int  # the highest among these batches


@dataclass(frozen=True)
class BatchSeries:
    """A policy's decide batches (how many in all) and their buckets, oldest first."""

    batches: int
    buckets: list[BatchBucket]


@dataclass(frozen=True)
class LastDecide:
    at: datetime
    model_version: int
    seconds: float | None  # None for a checkpoint older than migration 0002
