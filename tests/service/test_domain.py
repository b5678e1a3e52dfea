"""The wire's literal values are the domain's states (so the two cannot drift)."""

from __future__ import annotations

import typing

from service import schemas
from service.domain import DeadlineAction, DecisionState, FeedbackStatus, OutcomeSource, PolicySpec


def _literal(model: type, field: str) -> set[str]:
    annotation = model.model_fields[field].annotation
    if typing.get_origin(annotation) is typing.Literal:
        return set(typing.get_args(annotation))
    return {v for arg in typing.get_args(annotation) for v in typing.get_args(arg)}


def test_the_audit_record_names_the_domain_states_but_history():
    assert _literal(schemas.DecisionRecordOut, "state") == set(DecisionState) - {"history"}
    assert _literal(schemas.OutcomeOut, "source") == set(OutcomeSource) - {"history"}


def test_the_creation_body_names_the_deadline_actions_and_maps_to_a_spec():
    assert _literal(schemas.PolicyCreate, "deadline_action") == set(DeadlineAction)
    body = schemas.PolicyCreate.model_validate(
        {
            "name": "p",
            "algorithm": "plot",
            "features": 2,
            "outcome_deadline_seconds": 60.0,
            "deadline_action": "default",
        }
    )
    assert body.spec() == PolicySpec("p", "plot", {}, 2, None, None, 60.0, DeadlineAction.DEFAULT)
    assert schemas.FeedbackResult(decision_id="d", status="recorded").status is (
        FeedbackStatus.RECORDED
    )


def test_a_state_is_its_string():
    assert DecisionState.PENDING == "pending" and f"{OutcomeSource.CLIENT}" == "client"
