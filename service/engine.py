"""The use cases: create a policy, decide a batch, record feedback, import a loan book.

No HTTP, no SQL: each use case validates, runs the policy, stores through :class:`Store`, and
only then keeps the policy's new state (the live policies and their locks are in
:mod:`service.live`; the invariant there: a live policy never runs ahead of the database).
"""

from __future__ import annotations

import time
from collections.abc import Callable, Sequence
from dataclasses import replace
from datetime import datetime, timedelta
from typing import Any

import numpy as np

from service.budget import Spent, left
from service.controls import ControlledBatch, decide_batch
from service.core.errors import Conflict, InvalidInput, Problem, ServiceError
from service.db.store import Store, features_to_bytes, new_id
from service.domain import (
    DeadlineAction,
    DeadlineResolution,
    DecisionResult,
    FeedbackStatus,
    GroupOutcomes,
    HistoryLoan,
    NewDecision,
    OutcomeItem,
    OutcomeSource,
    PolicyMode,
    PolicyRecord,
    PolicySpec,
    PolicyStats,
    ShadowStats,
)
from service.encoding import APPLICANTS_LOC, schema_width
from service.live import LivePolicies, LivePolicy, no_policy, serialise_state
from service.metrics import ServiceMetrics
from service.params import CostLimits, validate_params
from service.policies import Decisions
from service.rules import validate_rules


class DecisionEngine:
    """Runs the use cases on the live policies.

    Parameters
    ----------
    store
        The persistence interface.
    metrics
        Where to count decisions and outcomes (optional).
    max_batch, max_outcomes
        The most applicants per decide and outcomes per feedback (or loans per import).
    clock
        The current time (aware UTC); decisions are stamped and the outcome deadline is
        measured with it. None: the database's clock (:attr:`Store.now`), the one clock that
        every process on a shared database reads.
    max_live
        The most policies kept in memory (:class:`~service.live.LivePolicies`).
    cost_limits
        The most a policy may cost per decide (refused at creation above it); None: the
        environment's settings.
    """

    def __init__(
        self,
        store: Store,
        metrics: ServiceMetrics | None = None,
        max_batch: int = 1024,
        max_outcomes: int = 10_000,
        clock: Callable[[], datetime] | None = None,
        max_live: int = 256,
        cost_limits: CostLimits | None = None,
    ):
        self.store = store
        self.metrics = metrics
        self.max_batch = max_batch
        self.max_outcomes = max_outcomes
        self.clock = clock or store.now
        self.cost_limits = cost_limits
        self.live = LivePolicies(store, max_live)

    # -- policies --------------------------------------------------------------------------------
    def create_policy(self, spec: PolicySpec) -> PolicyRecord:
        """Validate and store a new policy (it is loaded at its first request)."""
        n_features = schema_width(spec.schema) if spec.schema is not None else spec.features
        spec = replace(
            spec,
            params=validate_params(spec.algorithm, spec.params, n_features, self.cost_limits),
        )
        if n_features is None:
            raise InvalidInput(Problem(("body",), "give 'features' or 'schema'", "missing"))
        if spec.outcome_deadline_seconds is not None and spec.deadline_action is None:
            spec = replace(spec, deadline_action=DeadlineAction.DROP)
        spec = replace(spec, rules=validate_rules(spec.rules, spec.schema, n_features))
        return self.store.create_policy(spec, n_features)

    def set_mode(self, name: str, mode: PolicyMode) -> PolicyRecord:
        """Switch a policy between shadow and live; every process takes it at its next request
        on the policy (the catch-up compares the stored mode)."""
        record = self.record(name)
        with self.live.hold(name):
            self.store.set_mode(record.id, mode)
        return self.record(name)

    def groups(
        self, name: str, field: str, edges: Sequence[float] | None = None
    ) -> list[GroupOutcomes]:
        """Decisions and outcomes of a schema policy by the value of ``field`` (numeric fields
        in buckets: ``edges``, or 10 of equal width over the values seen), in the database."""
        record = self.record(name)
        fields = {f["name"]: f for f in (record.schema or {"fields": []})["fields"]}
        if field not in fields:
            raise InvalidInput(
                Problem(("query", "field"), f"no field {field!r} in the policy's schema", "unknown")
            )
        numeric = fields[field]["type"] == "numeric"
        if not numeric and edges is not None:
            raise InvalidInput(
                Problem(("query", "edges"), "edges apply to numeric fields", "invalid")
            )
        return self.store.group_outcomes(record.id, field, numeric, edges)

    def shadow_stats(self, record: PolicyRecord) -> ShadowStats | None:
        """How the policy's own decisions compare with the incumbent's (shadow decisions)."""
        stats = self.store.shadow_stats(record.id)
        return stats if stats.decisions else None

    def record(self, name: str) -> PolicyRecord:
        """The stored configuration of a policy; unknown names raise :class:`NotFound`."""
        record = self.store.get_policy(name)
        if record is None:
            raise no_policy(name)
        return record

    def list_policies(self, after: int = 0, limit: int | None = None) -> list[PolicyRecord]:
        """Policies in id order, from the one after id ``after``, at most ``limit``."""
        return self.store.list_policies(after, limit)

    def stats(self, policy_id: int) -> PolicyStats:
        return self.store.policy_stats(policy_id)

    # -- decide ----------------------------------------------------------------------------------
    def decide(
        self,
        name: str,
        applicants: list[Any],
        request_id: str | None = None,
        incumbent: Sequence[bool] | None = None,
    ) -> list[DecisionResult]:
        """Validate, resolve overdue loans, retrain and decide, store; in the applicants' order.

        ``request_id``, the client's idempotency key: if a decide with this key was stored, its
        decisions are returned as they were (nothing is trained or stored); the same key with
        other applicants is a 409. ``incumbent``: a shadow policy's incumbent decisions, one per
        applicant (required in shadow mode, refused otherwise).

        1. encode the applicants (a bad request changes nothing, not even deadlines);
        2. resolve the loans past the outcome deadline (learnt as defaults, or dropped);
        3. decide under the lender's controls (:func:`service.controls.decide_batch`: rules,
           the policy, which retrains first, the post-processing, the budget, the reasons);
        4. store the decisions and the new checkpoint in one transaction;
        5. only then keep the new state (frozen statistics, pending count) and count it.
        """
        _check_size("applicants", len(applicants), self.max_batch)
        with self.live.hold(name) as live:
            started = time.perf_counter()
            batch = live.encoder.encode(applicants)
            record = live.record
            _check_incumbent(record, incumbent, len(applicants))
            if request_id is not None:
                stored = self.store.decisions_of_request(record.id, request_id)
                if stored:
                    return _replayed(stored, batch.X, incumbent, request_id)
            with self.live.evicting_on_failure(live):
                now = self.clock()
                deadline = self._resolve_overdue(live, now)
                controlled = decide_batch(
                    live.policy, batch.X, applicants, record, self._spent(record), incumbent
                )
                decisions = controlled.decisions
                _check_finite(decisions, name)
                results = _results(controlled, live.policy.model_version)
                live.reached = self.store.record_decisions(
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
                    live.policy.model_version,
                    deadline,
                    batch.frozen_schema,
                    now,
                    decide_seconds=time.perf_counter() - started,
                    request_id=request_id,
                    expected=live.reached,
                )
            live.freeze_schema(batch.frozen_schema)
            if self.metrics:
                self.metrics.observe_decide(
                    name,
                    time.perf_counter() - started,
                    len(results),
                    int(decisions.accept.sum()),
                    int(decisions.exploratory.sum()),
                )
                if deadline and deadline.action == DeadlineAction.DEFAULT:
                    self.metrics.observe_outcomes(name, OutcomeSource.DEADLINE, len(deadline.ids))
        return results

    def _spent(self, record: PolicyRecord) -> Spent:
        """What the exploration budget's window has spent before this decide."""
        budget = record.exploration_budget
        if budget is None or record.mode != PolicyMode.LIVE:
            return Spent(0, 0.0)
        return self.store.exploration_spent(record.id, budget.get("window_batches", 1) - 1)

    def exploration(self, record: PolicyRecord) -> dict[str, Any] | None:
        """The budget's window: spent over the last ``window_batches`` decides, and what the
        next decide may still spend (None without a budget)."""
        budget = record.exploration_budget
        if budget is None:
            return None
        window = budget.get("window_batches", 1)
        report = left(budget, self._spent(record))
        spent = self.store.exploration_spent(record.id, window)
        return {
            **report,
            "spent_accepts": spent.accepts,
            "spent_expected_loss": spent.expected_loss,
        }

    def _resolve_overdue(self, live: LivePolicy, now: datetime) -> DeadlineResolution | None:
        """Find the loans past the deadline; with "default", learn them as defaults now (the
        decide's transaction stores them)."""
        record = live.record
        if record.outcome_deadline_seconds is None:
            return None
        cutoff = now - timedelta(seconds=record.outcome_deadline_seconds)
        overdue = self.store.overdue_decisions(record.id, cutoff, record.n_features)
        if not overdue.ids:
            return None
        action = record.deadline_action or DeadlineAction.DROP
        if action == DeadlineAction.DEFAULT:
            live.policy.learn(overdue.X, np.zeros(len(overdue.ids), np.float32))
        return DeadlineResolution(overdue.ids, action, new_id())

    # -- feedback --------------------------------------------------------------------------------
    def feedback(
        self, items: Sequence[OutcomeItem], policy_name: str | None = None
    ) -> list[FeedbackStatus]:
        """Store outcomes (all or none), then learn the new ones; per item recorded or
        duplicate. ``policy_name``: every item must be a decision of that policy.

        1. find the policies the items' decisions belong to, and hold their locks;
        2. classify and store in one transaction (:meth:`Store.record_outcomes`, which refuses
           unknown ids and conflicts: nothing stored);
        3. only then teach each policy its new outcomes.
        """
        _check_size("outcomes", len(items), self.max_outcomes)
        scope = self.record(policy_name).id if policy_name is not None else None
        owners = self.store.decision_policies([item.decision_id for item in items])
        involved = sorted({pid for pid in owners.values() if scope is None or pid == scope})
        with self.live.hold_many([self.live.name_of(pid) for pid in involved]) as lives:
            by_id = {live.record.id: live for live in lives}
            widths = {pid: live.record.n_features for pid, live in by_id.items()}
            try:
                reached = {pid: live.reached.last_outcome_id for pid, live in by_id.items()}
                recorded = self.store.record_outcomes(items, widths, scope, expected=reached)
            except ServiceError:  # refused whole: nothing was stored
                raise
            except BaseException:  # the commit may or may not have happened: reload
                for live in lives:
                    self.live.evict(live)
                raise
            with self.live.evicting_on_failure(*lives):
                for policy_id, (X, y) in recorded.learnt.items():
                    live = by_id[policy_id]
                    live.policy.learn(X, y)
                    live.reached = replace(
                        live.reached, last_outcome_id=recorded.last_outcome_ids[policy_id]
                    )
                    if self.metrics:
                        self.metrics.observe_outcomes(
                            live.record.name, OutcomeSource.CLIENT, len(y)
                        )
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
        with self.live.hold(name) as live:
            try:
                batch = live.encoder.encode(applicants)
            except InvalidInput as error:
                raise InvalidInput([_as_loan_problem(p) for p in error.problems]) from None
            record = live.record
            y = np.asarray(repaid, dtype=np.float32)
            with self.live.evicting_on_failure(live):
                last_outcome_id = self.store.record_history(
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
                    expected_last_outcome_id=live.reached.last_outcome_id,
                )
                live.policy.learn(batch.X, y)
                live.reached = replace(live.reached, last_outcome_id=last_outcome_id)
            live.freeze_schema(batch.frozen_schema)
            if self.metrics:
                self.metrics.observe_outcomes(name, OutcomeSource.HISTORY, len(y))
        return len(y)


def _results(batch: ControlledBatch, model_version: int) -> list[DecisionResult]:
    """What the client is told, one per applicant, each with a new decision id."""
    decisions, shadow = batch.decisions, batch.policy_accept
    return [
        DecisionResult(
            new_id(),
            bool(decisions.accept[i]),
            float(decisions.p_base[i]),
            float(decisions.p_decide[i]),
            bool(decisions.exploratory[i]),
            bool(decisions.pseudo_labelled[i]),
            model_version,
            batch.rule[i],
            batch.reasons[i],
            None if shadow is None else bool(shadow[i]),
        )
        for i in range(len(decisions))
    ]


def _check_finite(decisions: Decisions, name: str) -> None:
    """Training that yields non-finite numbers (inputs near float32's limit can overflow a
    network) is refused, nothing stored; the live copy is evicted with it (409)."""
    if np.isfinite(decisions.p_base).all() and np.isfinite(decisions.p_decide).all():
        return
    raise Conflict(
        Problem(
            ("path", "name"),
            f"policy {name!r}: training gave non-finite numbers (inputs too large for its "
            "network?); nothing was decided or stored",
            "policy_diverged",
        )
    )


def _check_incumbent(record: PolicyRecord, incumbent: Sequence[bool] | None, n: int) -> None:
    """A shadow policy's decide needs the incumbent's decisions, one per applicant; a live
    policy's takes none (422 naming ``body.incumbent``)."""
    shadow = record.mode == PolicyMode.SHADOW
    message = None
    if shadow and incumbent is None:
        message = "a shadow policy's decide needs 'incumbent': one decision per applicant"
    elif not shadow and incumbent is not None:
        message = "'incumbent' is for shadow policies (mode 'shadow')"
    elif incumbent is not None and len(incumbent) != n:
        message = f"'incumbent' has {len(incumbent)} decisions for {n} applicants"
    if message is not None:
        raise InvalidInput(Problem(("body", "incumbent"), message, "invalid_incumbent"))


def _replayed(
    stored: list[tuple[DecisionResult, bytes]],
    X: np.ndarray,
    incumbent: Sequence[bool] | None,
    request_id: str,
) -> list[DecisionResult]:
    """A retried decide's stored decisions, if it sent the same applicants and, in shadow mode,
    the same incumbent decisions (a shadow decision's ``accept`` is the incumbent's); 409
    otherwise, naming what differs."""
    if [features for _, features in stored] != [features_to_bytes(row) for row in X]:
        raise _reused(
            ("body", "request_id"), f"request_id {request_id!r} was used with other applicants"
        )
    if incumbent is not None and [result.accept for result, _ in stored] != list(incumbent):
        raise _reused(
            ("body", "incumbent"),
            f"request_id {request_id!r} was used with other incumbent decisions",
        )
    return [result for result, _ in stored]


def _reused(loc: tuple[str, ...], message: str) -> Conflict:
    return Conflict(Problem(loc, message, "request_id_reused"))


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
