"""/v1/policies: create, list and inspect policies; decide, feedback and history per policy."""

from __future__ import annotations

import math
from typing import Annotated

from fastapi import APIRouter, Query, Response, status

from service.api.deps import Authorized, EngineDep
from service.api.routes.common import PolicyName, decide_response, errors, policy_out
from service.api.routes.feedback import feedback_response, outcome_items
from service.core.errors import InvalidInput, Problem
from service.domain import FOUR_FIFTHS, PolicyMode, accept_rate_ratios
from service.schemas import (
    DecideRequest,
    DecideResponse,
    FeedbackRequest,
    FeedbackResponse,
    GroupOut,
    GroupsOut,
    HistoryRequest,
    HistoryResponse,
    PolicyCreate,
    PolicyList,
    PolicyOut,
    PolicyPatch,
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
    return policy_out(record, engine)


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
        policies=[policy_out(r, engine) for r in page],
        next=page[-1].id if len(records) > limit else None,
    )


@router.get("/{name}", response_model=PolicyOut, responses=errors(404))
def get_policy(name: PolicyName, engine: EngineDep) -> PolicyOut:
    """Configuration and stats: decisions, accepted, outcomes, pending, model_version, reward."""
    return policy_out(engine.record(name), engine)


@router.patch("/{name}", response_model=PolicyOut, responses=errors(404, 422))
def patch_policy(name: PolicyName, body: PolicyPatch, engine: EngineDep) -> PolicyOut:
    """Switch the policy between ``shadow`` and ``live``: every process takes the new mode at
    its next request on the policy."""
    return policy_out(engine.set_mode(name, PolicyMode(body.mode)), engine)


@router.get("/{name}/groups", response_model=GroupsOut, responses=errors(404, 422))
def groups(
    name: PolicyName,
    engine: EngineDep,
    field: Annotated[str, Query(min_length=1, max_length=128, description="A schema field.")],
    edges: Annotated[
        str | None,
        Query(max_length=4096, description="Numeric fields: bucket edges, e.g. '25,35,50'."),
    ] = None,
    limit: Annotated[int, Query(ge=1, le=MAX_PAGE)] = 100,
    offset: Annotated[int, Query(ge=0, le=2**31 - 1)] = 0,
) -> GroupsOut:
    """Decisions and outcomes by the value of ``field`` (numeric fields by bucket: ``edges``, or
    10 of equal width over the values seen), summed in the database, with each group's accept
    rate against the most accepted group's and the four-fifths flag."""
    found = engine.groups(name, field, _edges(edges))
    out = [
        GroupOut(
            value=g.value,
            decisions=g.decisions,
            accepted=g.accepted,
            accept_rate=g.accept_rate,
            exploratory_accepts=g.exploratory,
            outcomes=g.outcomes,
            repaid=g.repaid,
            repay_rate=g.repay_rate,
            reward=g.reward,
            accept_rate_ratio=ratio,
            below_four_fifths=ratio < FOUR_FIFTHS,
        )
        for g, ratio in zip(found, accept_rate_ratios(found), strict=True)
    ]
    page = out[offset : offset + limit]
    more = offset + limit < len(out)
    return GroupsOut(field=field, groups=page, next=offset + limit if more else None)


def _edges(text: str | None) -> list[float] | None:
    """``'25,35,50'`` as ascending finite numbers (422 naming ``query.edges`` otherwise)."""
    if text is None:
        return None
    try:
        edges = [float(part) for part in text.split(",")]
    except ValueError:
        edges = []
    if not edges or not all(math.isfinite(e) for e in edges) or edges != sorted(set(edges)):
        raise InvalidInput(
            Problem(("query", "edges"), "comma-separated ascending finite numbers", "invalid")
        )
    return edges


@router.post("/{name}/decide", response_model=DecideResponse, responses=errors(404, 409, 422))
def decide(name: PolicyName, body: DecideRequest, engine: EngineDep) -> Response:
    """Retrain as the policy prescribes, then decide each applicant (in order); every decision
    is stored before the response is sent. With ``request_id``, a retry of a stored decide
    returns its decisions as they were (the same key with other applicants: 409)."""
    return decide_response(engine.decide(name, body.applicants, body.request_id, body.incumbent))


@router.post("/{name}/feedback", response_model=FeedbackResponse, responses=errors(404, 409, 422))
def policy_feedback(name: PolicyName, body: FeedbackRequest, engine: EngineDep) -> FeedbackResponse:
    """Outcomes of this policy's decisions (an item of another policy: 404)."""
    return feedback_response(body, engine.feedback(outcome_items(body), policy_name=name))


@router.post("/{name}/history", response_model=HistoryResponse, responses=errors(404, 413, 422))
def import_history(name: PolicyName, body: HistoryRequest, engine: EngineDep) -> HistoryResponse:
    """Import a labelled loan book the lender decided before this policy (1 to
    max_outcomes_per_request loans, validated like decide's applicants, all or nothing): stored,
    in the policy's buffer from its next decide on, not counted as its decisions."""
    imported = engine.import_history(
        name, [loan.applicant for loan in body.loans], [loan.repaid for loan in body.loans]
    )
    return HistoryResponse(imported=imported, history=engine.stats(engine.record(name).id).history)
