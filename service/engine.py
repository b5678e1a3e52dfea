"""The decision engine: the live policies, and decide / feedback on them. No HTTP, no SQL.

Invariant: a live policy's in-memory state never runs ahead of the database. Each change is
committed first (decide: the decisions and the checkpoint in one transaction; feedback: the
outcomes) and only then kept; if anything fails half-way, the live policy is dropped from the
cache and the next request reloads it from what is stored.

Every request on one policy holds that policy's lock, so requests on it are serialised; feedback
holds the locks of all the policies it touches (taken in policy-id order: no deadlock) across
insert, commit and learn, so the order rows enter a policy's buffer is their outcome-id order, the
order a restart replays them in.
"""

from __future__ import annotations

import io
import logging
import threading
import time
import typing
from collections.abc import Callable, Iterator, Sequence
from contextlib import contextmanager
from dataclasses import dataclass, replace
from datetime import datetime, timedelta
from typing import Any

import numpy as np
import torch
from pydantic import ConfigDict, ValidationError, create_model

from service.core.errors import InvalidInput, NotFound, Problem, ServiceError, Unavailable
from service.db.models import utcnow
from service.db.store import (
    DeadlineResolution,
    DecisionResult,
    HistoryLoan,
    NewDecision,
    OutcomeItem,
    PolicyRecord,
    PolicyStats,
    Store,
    features_to_bytes,
    new_id,
)
from service.encoding import APPLICANTS_LOC, ApplicantEncoder, FiniteNumber, schema_width
from service.metrics import ServiceMetrics
from service.policies import POLICIES, Policy, hyper_parameter_names, limit_exploration, make_policy

log = logging.getLogger("service.engine")

# Service-side bounds on hyper-parameters, so a creation request cannot ask for a model that
# would exhaust memory or hang a decide: (low, high), inclusive; None is unbounded.
_PARAM_BOUNDS: dict[str, tuple[float | None, float | None]] = {
    "hidden": (1, 4096),
    "batch_size": (1, 4096),
    "steps": (0, 100_000),
    "clone_steps": (0, 100_000),
    "horizon": (0, None),
}
_POSITIVE = {"lr", "lam"}


def validate_params(algorithm: str, params: dict[str, Any]) -> dict[str, Any]:
    """Check hyper-parameters against the policy's ``__init__`` signature and types.

    Raises :class:`InvalidInput` naming ``["body", "params", name]`` for an unknown name, a
    value of the wrong type (strict: no bools for numbers, no NaN or infinities) or out of
    bounds, and ``["body", "params"]`` for what the policy's constructor itself refuses.
    """
    allowed = hyper_parameter_names(algorithm)
    loc = ("body", "params")
    unknown = [name for name in params if name not in allowed]
    if unknown:
        raise InvalidInput(
            [
                Problem(
                    (*loc, name),
                    f"unknown parameter for {algorithm}; allowed: {allowed}",
                    "unknown_parameter",
                )
                for name in unknown
            ]
        )
    hints = typing.get_type_hints(POLICIES[algorithm].__init__)
    fields: dict[str, Any] = {}
    for name in allowed:
        kind = hints.get(name, Any)
        # float parameters: finite numbers only (an unbounded PLOT radius is null, its default)
        kind = _finite(kind)
        fields[name] = (kind, None)
    model = create_model(f"{algorithm}_params", __config__=ConfigDict(strict=True), **fields)
    try:
        model.model_validate(params)
    except ValidationError as error:
        raise InvalidInput(
            [Problem((*loc, *e["loc"]), e["msg"], e["type"]) for e in error.errors()]
        ) from None
    problems = []
    for name, value in params.items():
        low, high = _PARAM_BOUNDS.get(name, (None, None))
        if value is None or isinstance(value, str):
            continue
        if (low is not None and value < low) or (high is not None and value > high):
            problems.append(Problem((*loc, name), f"must be in [{low}, {high}]", "out_of_range"))
        if name in _POSITIVE and not value > 0:
            problems.append(Problem((*loc, name), "must be > 0", "out_of_range"))
    if problems:
        raise InvalidInput(problems)
    try:
        make_policy(algorithm, 1, **params)
    except (ValueError, TypeError) as error:
        raise InvalidInput(Problem(loc, str(error), "invalid_parameters")) from None
    return dict(params)


def _finite(kind: Any) -> Any:
    if kind is float:
        return FiniteNumber
    args = typing.get_args(kind)
    if args and float in args:  # float | None
        return FiniteNumber | None
    return kind


@dataclass
class LivePolicy:
    """A policy in memory: the model, its encoder, its lock and a few live counters."""

    record: PolicyRecord
    policy: Policy
    encoder: ApplicantEncoder
    lock: threading.Lock
    pending: int
    valid: bool = True  # False once evicted: a thread that waited on the lock must reload


def serialise_state(policy: Policy) -> bytes:
    buffer = io.BytesIO()
    torch.save(policy.state_dict(), buffer)
    return buffer.getvalue()


def deserialise_state(blob: bytes) -> dict[str, Any]:
    return torch.load(io.BytesIO(blob), weights_only=True)


class DecisionEngine:
    """Keeps the live policies and runs decide and feedback on them.

    Parameters
    ----------
    store
        The persistence interface.
    metrics
        Where to count decisions and outcomes (optional).
    max_batch, max_outcomes
        The most applicants per decide and outcomes per feedback.
    clock
        The current time (aware UTC); the outcome deadline is measured with it.
    """

    def __init__(
        self,
        store: Store,
        metrics: ServiceMetrics | None = None,
        max_batch: int = 1024,
        max_outcomes: int = 10_000,
        clock: Callable[[], datetime] = utcnow,
    ):
        self.store = store
        self.metrics = metrics
        self.max_batch = max_batch
        self.max_outcomes = max_outcomes
        self.clock = clock
        self._live: dict[str, LivePolicy] = {}
        self._loading: dict[str, threading.Lock] = {}
        self._cache_lock = threading.Lock()
        self._names: dict[int, str] = {}

    # -- policies --------------------------------------------------------------------------------
    def create_policy(
        self,
        name: str,
        algorithm: str,
        params: dict[str, Any],
        features: int | None = None,
        schema: dict[str, Any] | None = None,
        max_exploratory: int | None = None,
        outcome_deadline_seconds: float | None = None,
        deadline_action: str | None = None,
    ) -> PolicyRecord:
        """Validate and store a new policy (it is loaded at its first request)."""
        params = validate_params(algorithm, params)
        n_features = schema_width(schema) if schema is not None else features
        if n_features is None:
            raise InvalidInput(Problem(("body",), "give 'features' or 'schema'", "missing"))
        if outcome_deadline_seconds is not None and deadline_action is None:
            deadline_action = "drop"
        return self.store.create_policy(
            name,
            algorithm,
            params,
            n_features,
            schema,
            max_exploratory,
            outcome_deadline_seconds,
            deadline_action,
        )

    def record(self, name: str) -> PolicyRecord:
        """The stored configuration of a policy; unknown names raise :class:`NotFound`."""
        record = self.store.get_policy(name)
        if record is None:
            raise _no_policy(name)
        return record

    def list_policies(self) -> list[PolicyRecord]:
        return self.store.list_policies()

    def stats(self, policy_id: int) -> PolicyStats:
        return self.store.policy_stats(policy_id)

    def load_all(self) -> None:
        """Load every stored policy (readiness); raises what a failing load raises."""
        for record in self.store.list_policies():
            self._get(record.name)

    # -- decide ----------------------------------------------------------------------------------
    def decide(self, name: str, applicants: list[Any]) -> list[DecisionResult]:
        """Resolve overdue loans, retrain, decide, store; in the applicants' order."""
        _check_size("applicants", len(applicants), self.max_batch)
        with self._hold(name) as live:
            started = time.perf_counter()
            # Validation first: a bad request must change nothing, not even resolve deadlines.
            batch = live.encoder.encode(applicants)
            record = live.record
            try:
                now = self.clock()
                deadline = self._overdue(live, now)
                decisions = live.policy.decide(batch.X)
                decisions = limit_exploration(decisions, record.max_exploratory)
                version = live.policy.model_version
                results = [
                    DecisionResult(
                        new_id(),
                        bool(decisions.accept[i]),
                        float(decisions.p_base[i]),
                        float(decisions.p_decide[i]),
                        bool(decisions.exploratory[i]),
                        bool(decisions.pseudo_labelled[i]),
                        version,
                    )
                    for i in range(len(decisions))
                ]
                self.store.record_decisions(
                    record.id,
                    [
                        # A vector applicant is its features: storing it twice (once as JSON,
                        # the slow part of a decide's write) would add nothing to the audit.
                        NewDecision(
                            result,
                            applicants[i] if record.schema is not None else None,
                            features_to_bytes(batch.X[i]),
                        )
                        for i, result in enumerate(results)
                    ],
                    serialise_state(live.policy),
                    version,
                    deadline,
                    batch.frozen_schema,
                    now,
                    decide_seconds=time.perf_counter() - started,
                )
            except BaseException:
                # The policy may have trained or learnt what is not stored: reload it.
                self._evict(live)
                raise
            if batch.frozen_schema is not None:
                live.record = replace(record, schema=batch.frozen_schema)
                live.encoder = ApplicantEncoder(record.n_features, batch.frozen_schema)
            accepted = int(decisions.accept.sum())
            resolved = len(deadline.ids) if deadline else 0
            live.pending += accepted - resolved
            if self.metrics:
                self.metrics.observe_decide(
                    name,
                    time.perf_counter() - started,
                    len(results),
                    accepted,
                    int(decisions.exploratory.sum()),
                )
                if deadline and deadline.action == "default":
                    self.metrics.observe_outcomes(name, "deadline", resolved)
                self.metrics.set_pending(name, live.pending)
        return results

    def _overdue(self, live: LivePolicy, now: datetime) -> DeadlineResolution | None:
        """Find the loans past the deadline; with "default", learn them as defaults now."""
        record = live.record
        if record.outcome_deadline_seconds is None:
            return None
        cutoff = now - timedelta(seconds=record.outcome_deadline_seconds)
        overdue = self.store.overdue_decisions(record.id, cutoff, record.n_features)
        if not overdue.ids:
            return None
        action = record.deadline_action or "drop"
        if action == "default":
            live.policy.learn(overdue.X, np.zeros(len(overdue.ids), np.float32))
        return DeadlineResolution(overdue.ids, action, new_id())

    # -- feedback --------------------------------------------------------------------------------
    def feedback(self, items: Sequence[OutcomeItem], policy_name: str | None = None) -> list[str]:
        """Store outcomes (all or none), then learn the new ones; per item "recorded" or
        "duplicate". ``policy_name``: every item must be a decision of that policy."""
        _check_size("outcomes", len(items), self.max_outcomes)
        scope = self.record(policy_name).id if policy_name is not None else None
        owners = self.store.decision_policies([item.decision_id for item in items])
        missing = [
            Problem(
                ("body", "outcomes", i, "decision_id"),
                "unknown decision_id"
                + ("" if item.decision_id not in owners else " in this policy"),
                "not_found",
            )
            for i, item in enumerate(items)
            if owners.get(item.decision_id) is None
            or (scope is not None and owners[item.decision_id] != scope)
        ]
        if missing:
            raise NotFound(missing)
        names = [self._name_of(policy_id) for policy_id in sorted(set(owners.values()))]
        with self._hold_many(names) as lives:
            by_id = {live.record.id: live for live in lives}
            try:
                recorded = self.store.record_outcomes(
                    items, {pid: live.record.n_features for pid, live in by_id.items()}, scope
                )
            except ServiceError:  # refused whole: nothing was stored
                raise
            except BaseException:
                for live in lives:  # the commit may or may not have happened: reload
                    self._evict(live)
                raise
            try:
                for policy_id, (X, y) in recorded.learnt.items():
                    live = by_id[policy_id]
                    live.policy.learn(X, y)
                    live.pending -= len(y)
                    if self.metrics:
                        self.metrics.observe_outcomes(live.record.name, "client", len(y))
                        self.metrics.set_pending(live.record.name, live.pending)
            except BaseException:
                for live in lives:
                    self._evict(live)
                raise
        return recorded.statuses

    # -- history ---------------------------------------------------------------------------------
    def import_history(self, name: str, applicants: list[Any], repaid: Sequence[bool]) -> int:
        """Store a lender's labelled loan book (all or none), then learn it as one batch.

        The loans go through the decide path's validation (``applicants`` as a decide request
        would send them; errors name ``["body", "loans", i, "applicant", ...]``), are stored
        (:meth:`Store.record_history`) and then learnt, so they are in the policy's buffer from
        its next decide on: a policy with data does not cold-start. They are not decisions of
        the policy. If this is the policy's first batch of applicants, the schema's missing
        statistics are frozen from it, as a first decide would. Returns the number imported.
        """
        _check_size("loans", len(applicants), self.max_outcomes)
        with self._hold(name) as live:
            try:
                batch = live.encoder.encode(applicants)
            except InvalidInput as error:
                raise InvalidInput([_as_loan_problem(p) for p in error.problems]) from None
            record = live.record
            y = np.asarray(repaid, dtype=np.float32)
            try:
                self.store.record_history(
                    record.id,
                    [
                        HistoryLoan(
                            applicants[i] if record.schema is not None else None,
                            features_to_bytes(batch.X[i]),
                            bool(repaid[i]),
                        )
                        for i in range(len(applicants))
                    ],
                    batch.frozen_schema,
                    self.clock(),
                )
                live.policy.learn(batch.X, y)
            except BaseException:
                self._evict(live)
                raise
            if batch.frozen_schema is not None:
                live.record = replace(record, schema=batch.frozen_schema)
                live.encoder = ApplicantEncoder(record.n_features, batch.frozen_schema)
            if self.metrics:
                self.metrics.observe_outcomes(name, "history", len(y))
        return len(y)

    def bulk_load_labelled(self, name: str, X: np.ndarray, y: np.ndarray) -> None:
        """Store labelled rows (benchmarks, imports) and learn them, as one learn call."""
        with self._hold(name) as live:
            try:
                self.store.bulk_insert_labelled(live.record.id, X, y)
                live.policy.learn(np.asarray(X, np.float32), np.asarray(y, np.float32))
            except BaseException:
                self._evict(live)
                raise

    # -- the cache -------------------------------------------------------------------------------
    def _name_of(self, policy_id: int) -> str:
        if policy_id not in self._names:
            self._names.update({r.id: r.name for r in self.store.list_policies()})
        return self._names[policy_id]

    def _get(self, name: str) -> LivePolicy:
        with self._cache_lock:
            live = self._live.get(name)
            if live is not None:
                return live
            known = name in self._loading
        # an unknown name is refused before it gets a loading lock, so it leaves nothing behind
        if not known and self.store.get_policy(name) is None:
            raise _no_policy(name)
        with self._cache_lock:
            loading = self._loading.setdefault(name, threading.Lock())
        with loading:  # one loader per policy; other policies are not held up
            with self._cache_lock:
                live = self._live.get(name)
            if live is not None:
                return live
            try:
                live = self._load(name)
            except ServiceError:
                raise
            except Exception as error:  # a stored state that cannot be read: not this request's
                log.exception("policy %s cannot be loaded", name)
                raise Unavailable(
                    Problem(
                        ("path", "name"),
                        f"policy {name!r} cannot be loaded: {error}",
                        "policy_unavailable",
                    )
                ) from error
            with self._cache_lock:
                self._live[name] = live
            return live

    def _load(self, name: str) -> LivePolicy:
        """Rebuild a policy from the store: its checkpoint, then its buffer.

        Outcomes up to the checkpoint's last outcome id are already in its state: they go back
        into the buffer only (``restore_labelled``). Later ones are learnt (``learn``) in their
        outcome-id order, grouped as they were first learnt, which gives exactly the state of a
        process that never stopped.
        """
        record = self.record(name)
        started = time.perf_counter()
        policy = make_policy(record.algorithm, record.n_features, **record.params)
        checkpoint = self.store.latest_checkpoint(record.id)
        rows = self.store.labelled_rows(record.id, record.n_features)
        restored = 0
        if checkpoint is not None:
            policy.load_state_dict(deserialise_state(checkpoint.state))
            restored = int(np.searchsorted(rows.outcome_ids, checkpoint.last_outcome_id, "right"))
            if restored:
                policy.restore_labelled(rows.X[:restored], rows.y[:restored])
        start = restored
        for end in range(restored + 1, len(rows.y) + 1):
            if end == len(rows.y) or rows.learn_batches[end] != rows.learn_batches[start]:
                policy.learn(rows.X[start:end], rows.y[start:end])
                start = end
        stats = self.store.policy_stats(record.id)
        self._names[record.id] = record.name
        if self.metrics:
            self.metrics.set_pending(name, stats.pending)
        log.info(
            "loaded policy %s: model version %d, %d labelled rows (%d after the checkpoint) "
            "in %.0f ms",
            name,
            policy.model_version,
            len(rows.y),
            len(rows.y) - restored,
            1000 * (time.perf_counter() - started),
        )
        return LivePolicy(
            record,
            policy,
            ApplicantEncoder(record.n_features, record.schema),
            threading.Lock(),
            stats.pending,
        )

    def _evict(self, live: LivePolicy) -> None:
        live.valid = False
        with self._cache_lock:
            if self._live.get(live.record.name) is live:
                del self._live[live.record.name]
        log.warning("dropped policy %s from memory: it reloads from the database", live.record.name)

    def evict_all(self) -> None:
        """Forget every live policy (they reload from the database when next used)."""
        with self._cache_lock:
            lives = list(self._live.values())
        for live in lives:
            with live.lock:
                self._evict(live)

    @contextmanager
    def _hold(self, name: str) -> Iterator[LivePolicy]:
        while True:
            live = self._get(name)
            live.lock.acquire()
            if live.valid:
                break
            live.lock.release()  # evicted while we waited: take the reloaded one
        try:
            yield live
        finally:
            live.lock.release()

    @contextmanager
    def _hold_many(self, names: Sequence[str]) -> Iterator[list[LivePolicy]]:
        """Hold several policies' locks, taken in the given (policy-id) order."""
        while True:
            held: list[LivePolicy] = []
            for name in names:
                live = self._get(name)
                live.lock.acquire()
                held.append(live)
            if all(live.valid for live in held):
                break
            for live in reversed(held):
                live.lock.release()
        try:
            yield held
        finally:
            for live in reversed(held):
                live.lock.release()


def _check_size(field: str, size: int, limit: int) -> None:
    """422 naming the body field when a request carries more items than the server takes."""
    if size > limit:
        raise InvalidInput(
            Problem(("body", field), f"at most {limit} {field} per request", "too_long")
        )


def _as_loan_problem(problem: Problem) -> Problem:
    """The encoder names ``["body", "applicants", i, ...]``; in a history import the applicant
    is ``["body", "loans", i, "applicant", ...]``."""
    if problem.loc[:2] != APPLICANTS_LOC:
        return problem
    rest = problem.loc[2:]
    loc = ("body", "loans", *rest[:1], "applicant", *rest[1:]) if rest else ("body", "loans")
    return replace(problem, loc=loc)


def _no_policy(name: str) -> NotFound:
    return NotFound(Problem(("path", "name"), f"no policy named {name!r}", "not_found"))
