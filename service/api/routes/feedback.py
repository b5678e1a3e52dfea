"""POST /v1/feedback (any policy) and POST /feedback (the default policy)."""

from __future__ import annotations

from fastapi import APIRouter

from service.api.deps import Authorized, EngineDep, SettingsDep
from service.api.routes.common import errors
from service.api.routes.decisions import default_policy_name
from service.domain import FeedbackStatus, OutcomeItem
from service.schemas import FeedbackRequest, FeedbackResponse, FeedbackResult

router = APIRouter(tags=["feedback"], dependencies=Authorized, responses=errors(401))


def outcome_items(body: FeedbackRequest) -> list[OutcomeItem]:
    return [OutcomeItem(o.decision_id, o.repaid) for o in body.outcomes]


def feedback_response(body: FeedbackRequest, statuses: list[FeedbackStatus]) -> FeedbackResponse:
    return FeedbackResponse(
        results=[
            FeedbackResult(decision_id=o.decision_id, status=s)
            for o, s in zip(body.outcomes, statuses, strict=True)
        ]
    )


@router.post("/v1/feedback", response_model=FeedbackResponse, responses=errors(404, 409, 422))
def feedback(body: FeedbackRequest, engine: EngineDep) -> FeedbackResponse:
    """One or many outcomes, of any policies, at any time, in any order. Unknown id: 404; a
    rejected decision or a different second outcome: 409; the same outcome again: "duplicate".
    A request with any bad item is refused whole."""
    return feedback_response(body, engine.feedback(outcome_items(body)))


@router.post("/feedback", response_model=FeedbackResponse, responses=errors(404, 409, 422))
def default_feedback(
    body: FeedbackRequest, engine: EngineDep, settings: SettingsDep
) -> FeedbackResponse:
    """Outcomes of the default policy's decisions."""
    name = default_policy_name(settings)
    return feedback_response(body, engine.feedback(outcome_items(body), policy_name=name))
