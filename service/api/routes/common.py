"""Serialisers shared by the routers."""

from __future__ import annotations

from typing import Annotated

from fastapi import Path, Response

from service.domain import DecisionResult, PolicyRecord, ShadowStats
from service.engine import DecisionEngine
from service.schemas import (
    DecideResponse,
    DecisionOut,
    ErrorResponse,
    ExplorationOut,
    PolicyOut,
    PolicyStatsOut,
    ShadowOut,
)

# A policy's name in a path: what creation allows (schemas.PolicyCreate.name), so a name that
# cannot exist (a NUL, 10 kB) is a 422 naming it before anything is looked up.
PolicyName = Annotated[
    str, Path(min_length=1, max_length=64, pattern=r"^[A-Za-z0-9][A-Za-z0-9_.\-]{0,63}$")
]


def policy_out(record: PolicyRecord, engine: DecisionEngine) -> PolicyOut:
    """The policy as GET returns it: configuration, counters, and the controls' state."""
    stats = engine.stats(record.id)
    exploration = engine.exploration(record)
    shadow = engine.shadow_stats(record)
    return PolicyOut(
        name=record.name,
        algorithm=record.algorithm,
        params=record.params,
        features=record.n_features,
        applicant_schema=record.schema,
        max_exploratory=record.max_exploratory,
        outcome_deadline_seconds=record.outcome_deadline_seconds,
        deadline_action=record.deadline_action,
        created_at=record.created_at,
        rules=record.rules,
        exploration_budget=record.exploration_budget,
        mode=record.mode.value,
        stats=PolicyStatsOut(**vars(stats), reward=stats.reward),
        exploration=None if exploration is None else ExplorationOut(**exploration),
        shadow=None if shadow is None else _shadow_out(shadow),
    )


def _shadow_out(stats: ShadowStats) -> ShadowOut:
    def rate(repaid: int, outcomes: int) -> float | None:
        return repaid / outcomes if outcomes else None

    return ShadowOut(
        decisions=stats.decisions,
        agreement=stats.agreed / stats.decisions,
        would_accept_outcomes=stats.would_accept_outcomes,
        would_accept_repay_rate=rate(stats.would_accept_repaid, stats.would_accept_outcomes),
        would_reject_outcomes=stats.would_reject_outcomes,
        would_reject_repay_rate=rate(stats.would_reject_repaid, stats.would_reject_outcomes),
    )


def decide_response(results: list[DecisionResult]) -> Response:
    """The decisions, serialised by pydantic directly: FastAPI's generic path (re-validate, then
    jsonable_encoder) was a visible part of the decide overhead (docs/BENCHMARKS.md). The routes
    keep ``response_model=DecideResponse`` for the OpenAPI schema."""
    body = DecideResponse(decisions=[DecisionOut(**vars(r)) for r in results])
    return Response(body.model_dump_json(), media_type="application/json")


def errors(*codes: int) -> dict[int | str, dict[str, object]]:
    """OpenAPI ``responses`` entries for the error statuses a route can answer."""
    return {code: {"model": ErrorResponse} for code in codes}
