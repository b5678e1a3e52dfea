"""POST /decide (the default policy) and GET /v1/decisions/{decision_id} (the audit record)."""

from __future__ import annotations

import json

from fastapi import APIRouter, Response

from service.api.deps import Authorized, EngineDep, SettingsDep, StoreDep
from service.api.routes.common import decide_response, errors
from service.core.config import Settings
from service.core.errors import NotFound, Problem
from service.schemas import DecideRequest, DecideResponse, DecisionRecordOut

router = APIRouter(tags=["decisions"], dependencies=Authorized, responses=errors(401))


def default_policy_name(settings: Settings) -> str:
    if settings.default_policy is None:
        raise NotFound(
            Problem(
                ("path",),
                "no default policy is configured (PLOT_DEFAULT_POLICY / --default-policy)",
                "not_found",
            )
        )
    return json.loads(settings.default_policy)["name"]


@router.post("/decide", response_model=DecideResponse, responses=errors(404, 409, 422))
def default_decide(body: DecideRequest, engine: EngineDep, settings: SettingsDep) -> Response:
    """Decide with the default policy (set in the settings): no set-up call needed."""
    return decide_response(
        engine.decide(
            default_policy_name(settings), body.applicants, body.request_id, body.incumbent
        )
    )


@router.get("/v1/decisions/{decision_id}", response_model=DecisionRecordOut, responses=errors(404))
def get_decision(decision_id: str, store: StoreDep) -> DecisionRecordOut:
    """The stored audit record: the applicant as sent and as encoded, every returned field, the
    outcome if any, and timestamps."""
    record = store.get_decision(decision_id)
    if record is None:
        raise NotFound(Problem(("path", "decision_id"), "unknown decision_id", "not_found"))
    return DecisionRecordOut(**record)
