"""Serialisers shared by the routers."""

from __future__ import annotations

from fastapi import Response

from service.domain import DecisionResult, PolicyRecord, PolicyStats
from service.schemas import (
    DecideResponse,
    DecisionOut,
    ErrorResponse,
    PolicyOut,
    PolicyStatsOut,
)


def policy_out(record: PolicyRecord, stats: PolicyStats) -> PolicyOut:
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
        stats=PolicyStatsOut(**vars(stats), reward=stats.reward),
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
