"""/v1/policies: create, list and inspect policies; decide, feedback and history per policy."""

from __future__ import annotations

from typing import Annotated

from fastapi import APIRouter, Query, Response, status

from service.api.deps import Authorized, EngineDep
from service.api.routes.common import decide_response, errors, policy_out
from service.api.routes.feedback import feedback_response, outcome_items
from service.schemas import (
    DecideRequest,
    DecideResponse,
    FeedbackRequest,
    FeedbackResponse,
    HistoryRequest,
    HistoryResponse,
    PolicyCreate,
    PolicyList,
    PolicyOut,
)

MAX_PAGE = 1000  # policies per page of GET /v1/policies

router = APIRouter(
    prefix="/v1/policies", tags=["policies"], dependencies=Authorized, responses=errors(401)
)


# Sync routes (plain def): FastAPI runs them in its thread pool, so training never blocks the
# event loop; the engine's per-policy locks serialise requests on one policy.
@router.post(
    "", status_code=status.HTTP_201_CREATED, response_model=PolicyOut, responses=errors(409, 422)
)
def create_policy(body: PolicyCreate, engine: EngineDep) -> PolicyOut:
    """Create a named policy. The same name again: 409."""
    record = engine.create_policy(body.spec())
    return policy_out(record, engine.stats(record.id))


@router.get("", response_model=PolicyList, responses=errors(422))
def list_policies(
    engine: EngineDep,
    limit: Annotated[int, Query(ge=1, le=MAX_PAGE, description="Policies per page.")] = 100,
    after: Annotated[
        int, Query(ge=0, le=2**31 - 1, description="The previous page's `next` (0: the first).")
    ] = 0,
) -> PolicyList:
    """Policies in creation order with their configuration and stats, a page at a time: pass
    the response's ``next`` as ``after`` for the next page (``next`` is null on the last)."""
    records = engine.list_policies(after, limit + 1)
    page = records[:limit]
    return PolicyList(
        policies=[policy_out(r, engine.stats(r.id)) for r in page],
        next=page[-1].id if len(records) > limit else None,
    )


@router.get("/{name}", response_model=PolicyOut, responses=errors(404))
def get_policy(name: str, engine: EngineDep) -> PolicyOut:
    """Configuration and stats: decisions, accepted, outcomes, pending, model_version, reward."""
    record = engine.record(name)
    return policy_out(record, engine.stats(record.id))


@router.post("/{name}/decide", response_model=DecideResponse, responses=errors(404, 409, 422))
def decide(name: str, body: DecideRequest, engine: EngineDep) -> Response:
    """Retrain as the policy prescribes, then decide each applicant (in order); every decision
    is stored before the response is sent. With ``request_id``, a retry of a stored decide
    returns its decisions as they were (the same key with other applicants: 409)."""
    return decide_response(engine.decide(name, body.applicants, body.request_id))


@router.post("/{name}/feedback", response_model=FeedbackResponse, responses=errors(404, 409, 422))
def policy_feedback(name: str, body: FeedbackRequest, engine: EngineDep) -> FeedbackResponse:
    """Outcomes of this policy's decisions (an item of another policy: 404)."""
    return feedback_response(body, engine.feedback(outcome_items(body), policy_name=name))


@router.post("/{name}/history", response_model=HistoryResponse, responses=errors(404, 413, 422))
def import_history(name: str, body: HistoryRequest, engine: EngineDep) -> HistoryResponse:
    """Import a labelled loan book the lender decided before this policy (1 to
    max_outcomes_per_request loans, validated like decide's applicants, all or nothing): stored,
    in the policy's buffer from its next decide on, not counted as its decisions."""
    imported = engine.import_history(
        name, [loan.applicant for loan in body.loans], [loan.repaid for loan in body.loans]
    )
    return HistoryResponse(imported=imported, history=engine.stats(engine.record(name).id).history)
