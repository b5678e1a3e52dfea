"""Request and response bodies of the HTTP API (pydantic), with examples for ``/docs``.

Requests are strict: a bool is not a number, ``"8"`` is not an integer, and floats must be finite
(Python's json parser accepts ``NaN`` and ``Infinity``; they are refused with 422 naming the field).
Unknown top-level keys are refused too, so a typo cannot silently drop an option.
"""

from __future__ import annotations

import re
from datetime import datetime
from typing import TYPE_CHECKING, Annotated, Any, Literal

from pydantic import (
    AfterValidator,
    BaseModel,
    ConfigDict,
    Field,
    WithJsonSchema,
    model_validator,
)
from pydantic_core import PydanticCustomError

from service.domain import DeadlineAction, FeedbackStatus, PolicyMode, PolicySpec
from service.encoding import FiniteNumber
from service.policies import POLICIES

if TYPE_CHECKING:
    Algorithm = str
else:  # the servable algorithms, in the registry's order (not a second list to keep in step)
    Algorithm = Literal[tuple(POLICIES)]
MAX_FEATURES = 4096
MAX_DEADLINE = 100 * 365 * 86400  # seconds: a century; beyond, datetime arithmetic overflows
# The largest integer any request field takes: a signed 32-bit integer, what every database's
# INTEGER column holds (SQLite stores up to 64 bits, PostgreSQL's INTEGER 32; 1e20 overflows
# both, which was a 500 / 503). A cap on exploratory accepts beyond any batch size is no cap.
MAX_INT = 2**31 - 1

# C0 and C1 control characters (NUL included) and lone UTF-16 surrogates: no name, id or category
# needs them, PostgreSQL refuses NUL in text, and a lone surrogate cannot be encoded as UTF-8 for
# the database at all. Refused at validation, naming the field.
_UNPRINTABLE = re.compile("[\x00-\x1f\x7f-\x9f\ud800-\udfff]")


def _printable(value: str) -> str:
    if _UNPRINTABLE.search(value):
        raise PydanticCustomError(
            "control_character", "control characters and lone surrogates are not allowed"
        )
    return value


Printable = Annotated[str, AfterValidator(_printable)]
"""A string without control characters (see ``_UNPRINTABLE``); length bounds go beside it."""

_REQUEST = ConfigDict(strict=True, extra="forbid", populate_by_name=True)


class SchemaField(BaseModel):
    """One applicant field: numeric (standardised) or categorical (one-hot, in listed order)."""

    model_config = _REQUEST

    # No '"' or '\\': the groups query reads the field out of the stored JSON, and SQLite's JSON
    # path (as SQLAlchemy writes it) cannot escape them.
    name: Printable = Field(min_length=1, max_length=128, pattern=r'^[^"\\]+$')
    type: Literal["numeric", "categorical"]
    categories: list[Annotated[Printable, Field(min_length=1, max_length=128)]] | None = Field(
        None, min_length=1, max_length=MAX_FEATURES, description="Categorical fields only."
    )
    input: bool = Field(
        True,
        description="False: validated and stored with each decision but never given to the "
        "model (e.g. a protected attribute kept to monitor outcomes by group).",
    )
    mean: FiniteNumber | None = Field(None, description="Numeric: scaling mean (optional).")
    std: Annotated[FiniteNumber, Field(gt=0)] | None = Field(
        None,
        description="Numeric: scaling std (optional; with mean). Absent: frozen from the "
        "first decide request's applicants.",
    )

    @model_validator(mode="after")
    def _consistent(self) -> SchemaField:
        if self.type == "categorical":
            if not self.categories:
                raise ValueError("a categorical field needs its 'categories'")
            if len(set(self.categories)) != len(self.categories):
                raise ValueError("categories must be distinct")
            if self.mean is not None or self.std is not None:
                raise ValueError("mean/std apply to numeric fields only")
        else:
            if self.categories is not None:
                raise ValueError("a numeric field has no categories")
            if (self.mean is None) != (self.std is None):
                raise ValueError("give both mean and std, or neither")
        return self


class ApplicantSchema(BaseModel):
    """Named applicant fields; applicants are then JSON objects keyed by these names."""

    model_config = _REQUEST

    fields: list[SchemaField] = Field(min_length=1, max_length=MAX_FEATURES)

    @model_validator(mode="after")
    def _distinct(self) -> ApplicantSchema:
        names = [f.name for f in self.fields]
        if len(set(names)) != len(names):
            raise ValueError("field names must be distinct")
        width = sum(
            1 if f.type == "numeric" else len(f.categories or []) for f in self.fields if f.input
        )
        if width == 0:
            raise ValueError("at least one field must be an input of the model")
        if width > MAX_FEATURES:
            raise ValueError(f"the schema encodes to {width} features, more than {MAX_FEATURES}")
        return self


RuleValue = FiniteNumber | Annotated[Printable, Field(min_length=1, max_length=128)]


class RuleIn(BaseModel):
    """A hard rule (service/rules.py): applicants failing it are rejected whatever the model
    says. ``field`` for a schema policy, ``feature`` (a column index) for a vector policy."""

    model_config = _REQUEST

    name: Printable = Field(min_length=1, max_length=128)
    field: Printable | None = Field(None, min_length=1, max_length=128)
    feature: Annotated[int, Field(ge=0, lt=MAX_FEATURES)] | None = None
    op: Literal[">=", ">", "<=", "<", "==", "!=", "in", "not_in"]
    value: RuleValue | Annotated[list[RuleValue], Field(min_length=1, max_length=4096)]

    @model_validator(mode="after")
    def _one_target(self) -> RuleIn:
        if (self.field is None) == (self.feature is None):
            raise ValueError("give exactly one of 'field' (schema) or 'feature' (vector)")
        return self


class ExplorationBudgetIn(BaseModel):
    """Over the last ``window_batches`` decides, at most ``max_accepts`` exploratory accepts
    and at most ``max_expected_loss`` of expected loss (sum of 1 - p_base) among them."""

    model_config = _REQUEST

    max_accepts: Annotated[int, Field(ge=0, le=MAX_INT)] | None = None
    max_expected_loss: Annotated[FiniteNumber, Field(ge=0, le=1e12)] | None = None
    window_batches: int = Field(1, ge=1, le=100_000)


class PolicyCreate(BaseModel):
    """POST /v1/policies. Give exactly one of ``features`` (a count) or ``schema``."""

    model_config = ConfigDict(
        **_REQUEST,
        json_schema_extra={
            "examples": [
                {
                    "name": "personal-loans",
                    "algorithm": "plot",
                    "params": {"epsilon": 0.1},
                    "features": 8,
                },
                {
                    "name": "bank",
                    "algorithm": "plot",
                    "params": {"seed": 3},
                    "schema": {
                        "fields": [
                            {"name": "age", "type": "numeric"},
                            {
                                "name": "job",
                                "type": "categorical",
                                "categories": ["admin", "services"],
                            },
                        ]
                    },
                    "max_exploratory": 4,
                    "outcome_deadline_seconds": 7776000,
                    "deadline_action": "default",
                },
            ]
        },
    )

    name: str = Field(
        pattern=r"^[A-Za-z0-9][A-Za-z0-9_.\-]{0,63}$", description="URL-safe, 1-64 characters."
    )
    algorithm: Algorithm
    params: dict[str, Any] = Field(
        default_factory=dict,
        description="Hyper-parameters of the algorithm (its __init__ arguments, e.g. epsilon, "
        "steps, clone_steps, hidden, lr, seed).",
    )
    features: Annotated[int, Field(ge=1, le=MAX_FEATURES)] | None = None
    applicant_schema: ApplicantSchema | None = Field(None, alias="schema")
    max_exploratory: Annotated[int, Field(ge=0, le=MAX_INT)] | None = Field(
        None, description="At most this many exploratory (optimism) accepts per batch."
    )
    outcome_deadline_seconds: Annotated[FiniteNumber, Field(gt=0, le=MAX_DEADLINE)] | None = Field(
        None, description="A pending loan older than this is resolved at the next decide."
    )
    deadline_action: Literal["drop", "default"] | None = Field(
        None,
        description="'drop' (never learnt) or 'default' (learnt as not repaid); 'drop' if omitted.",
    )
    rules: list[RuleIn] = Field(
        default_factory=list, max_length=64, description="Hard rules (docs/SERVICE.md)."
    )
    exploration_budget: ExplorationBudgetIn | None = None
    mode: Literal["live", "shadow"] = Field(
        "live", description="'shadow': the incumbent decides (sent with each decide)."
    )

    @model_validator(mode="after")
    def _one_input_form(self) -> PolicyCreate:
        if (self.features is None) == (self.applicant_schema is None):
            raise ValueError("give exactly one of 'features' or 'schema'")
        if self.deadline_action is not None and self.outcome_deadline_seconds is None:
            raise ValueError("'deadline_action' needs 'outcome_deadline_seconds'")
        return self

    def spec(self) -> PolicySpec:
        """The domain's specification of the policy this body asks for."""
        schema = self.applicant_schema
        return PolicySpec(
            name=self.name,
            algorithm=self.algorithm,
            params=self.params,
            features=self.features,
            schema=_stored_schema(schema) if schema is not None else None,
            max_exploratory=self.max_exploratory,
            outcome_deadline_seconds=self.outcome_deadline_seconds,
            deadline_action=None
            if self.deadline_action is None
            else DeadlineAction(self.deadline_action),
            rules=[rule.model_dump(exclude_none=True) for rule in self.rules],
            exploration_budget=None
            if self.exploration_budget is None
            else self.exploration_budget.model_dump(exclude_none=True),
            mode=PolicyMode(self.mode),
        )


def _stored_schema(schema: ApplicantSchema) -> dict[str, Any]:
    """The schema as stored: given options only, ``input`` only where it is false."""
    stored = schema.model_dump(exclude_none=True)
    for field in stored["fields"]:
        if field.get("input", True):
            field.pop("input", None)
    return stored


class PolicyStatsOut(BaseModel):
    decisions: int
    accepted: int
    exploratory: int
    outcomes: int
    repaid: int
    defaulted: int
    pending: int
    expired: int
    model_version: int
    reward: int = Field(description="repaid - defaulted, among the outcomes received.")
    history: int = Field(
        0, description="Loans imported with POST .../history (in none of the counts above)."
    )
    history_repaid: int = Field(0, description="Of those, the repaid ones.")


class ExplorationOut(BaseModel):
    """The exploration budget's window: spent over the last ``window_batches`` decides, and
    what the next decide may still spend (null: no cap of that kind)."""

    window_batches: int
    spent_accepts: int
    spent_expected_loss: float
    left_accepts: int | None
    left_expected_loss: float | None


class ShadowOut(BaseModel):
    """A shadow policy against the incumbent: agreement, and among the incumbent's loans with an
    outcome, the repay rate of those the policy would have accepted and would have rejected."""

    decisions: int
    agreement: float
    would_accept_outcomes: int
    would_accept_repay_rate: float | None
    would_reject_outcomes: int
    would_reject_repay_rate: float | None


class PolicyOut(BaseModel):
    model_config = ConfigDict(populate_by_name=True, serialize_by_alias=True)

    name: str
    algorithm: Algorithm
    params: dict[str, Any]
    features: int = Field(description="The encoded input width.")
    applicant_schema: dict[str, Any] | None = Field(None, alias="schema")
    max_exploratory: int | None
    outcome_deadline_seconds: float | None
    deadline_action: str | None
    created_at: datetime
    rules: list[dict[str, Any]] = Field(default_factory=list)
    exploration_budget: dict[str, Any] | None = None
    mode: Literal["live", "shadow"] = "live"
    stats: PolicyStatsOut
    exploration: ExplorationOut | None = None
    shadow: ShadowOut | None = None


class PolicyPatch(BaseModel):
    """PATCH /v1/policies/{name}: switch between shadow and live."""

    model_config = _REQUEST

    mode: Literal["live", "shadow"]


class GroupOut(BaseModel):
    value: str = Field(description="The field's value, or a numeric bucket '[a, b)'.")
    decisions: int
    accepted: int
    accept_rate: float
    exploratory_accepts: int
    outcomes: int
    repaid: int
    repay_rate: float | None
    reward: int
    accept_rate_ratio: float = Field(description="To the group with the highest accept rate.")
    below_four_fifths: bool = Field(description="accept_rate_ratio < 0.8 (the four-fifths rule).")


class GroupsOut(BaseModel):
    field: str
    groups: list[GroupOut]
    next: int | None = Field(None, description="The offset of the next page; null on the last.")


class PolicyList(BaseModel):
    policies: list[PolicyOut]
    next: int | None = Field(
        None, description="Pass as `after` for the next page; null on the last page."
    )


_APPLICANT_JSON_SCHEMA = {
    "anyOf": [
        {
            "type": "array",
            "items": {"type": "number"},
            "description": "A policy made with 'features': exactly that many finite numbers.",
        },
        {
            "type": "object",
            "additionalProperties": {"type": ["number", "string"]},
            "description": "A policy made with a 'schema': every field, by name, and no other.",
        },
    ]
}


class DecideRequest(BaseModel):
    """POST /v1/policies/{name}/decide and POST /decide: 1..max_batch applicants.

    Each applicant is checked against the policy's form (vector length, field names, types,
    categories, finite numbers) by the policy's encoder, which names the field in its errors.
    """

    model_config = ConfigDict(
        strict=True,
        extra="forbid",
        json_schema_extra={
            "examples": [
                {"applicants": [[0.1, 2.0, -0.3, 1.0, 0.0, 0.5, 1.2, -1.0]]},
                {"applicants": [{"age": 41, "job": "admin"}, {"age": 23, "job": "services"}]},
            ]
        },
    )

    applicants: Annotated[
        list[Any],
        Field(min_length=1),
        WithJsonSchema({"type": "array", "minItems": 1, "items": _APPLICANT_JSON_SCHEMA}),
    ]
    incumbent: list[bool] | None = Field(
        None,
        description="Shadow policies: the incumbent's decision for each applicant, in order.",
    )
    request_id: str | None = Field(
        None,
        min_length=1,
        max_length=128,
        pattern=r"^[A-Za-z0-9._:\-]+$",
        description="Optional idempotency key of the client (1-128 characters of "
        "[A-Za-z0-9._:-]): a decide with a key already stored for the policy returns the "
        "decisions stored then; the same key with other applicants: 409.",
    )


class DecisionOut(BaseModel):
    decision_id: str = Field(description="32 hex digits; send it back with the outcome.")
    accept: bool
    p_base: float = Field(description="The base model's probability of repayment.")
    p_decide: float = Field(description="The probability the decision was taken on.")
    exploratory: bool = Field(description="Accepted although the base model would reject.")
    pseudo_labelled: bool = Field(description="PLOT: the point got a positive pseudo-label.")
    model_version: int
    rule: str | None = Field(None, description="The first hard rule the applicant failed.")
    reasons: list[dict[str, Any]] = Field(
        default_factory=list,
        description="A rejection's reasons: [{'field', 'effect'}] (the inputs that lowered the "
        "base model's score most, in logit units) or [{'rule'}]; [] for an accept.",
    )
    policy_accept: bool | None = Field(
        None, description="Shadow mode: what the policy would have decided."
    )


class DecideResponse(BaseModel):
    decisions: list[DecisionOut]


class OutcomeIn(BaseModel):
    model_config = _REQUEST

    decision_id: Printable = Field(min_length=1, max_length=64)
    repaid: bool


class FeedbackRequest(BaseModel):
    """POST /v1/feedback: outcomes of accepted decisions, refused whole if any item is bad."""

    model_config = ConfigDict(
        **_REQUEST,
        json_schema_extra={
            "examples": [
                {"outcomes": [{"decision_id": "3f2a0c1e9b7d4c55a1e2f3b4c5d6e7f8", "repaid": True}]}
            ]
        },
    )

    outcomes: list[OutcomeIn] = Field(min_length=1)


class LoanIn(BaseModel):
    model_config = _REQUEST

    applicant: Annotated[Any, WithJsonSchema(_APPLICANT_JSON_SCHEMA)] = Field(
        description="As a decide request would send it: a vector, or an object of the schema."
    )
    repaid: bool


class HistoryRequest(BaseModel):
    """POST /v1/policies/{name}/history: a lender's existing loan book, with outcomes.

    Refused whole if any loan is bad. The loans join the policy's training buffer (from its next
    decide on) and are not counted as its decisions.
    """

    model_config = ConfigDict(
        **_REQUEST,
        json_schema_extra={
            "examples": [
                {
                    "loans": [
                        {"applicant": [0.1, 2.0, -0.3, 1.0, 0.0, 0.5, 1.2, -1.0], "repaid": True}
                    ]
                },
                {"loans": [{"applicant": {"age": 41, "job": "admin"}, "repaid": False}]},
            ]
        },
    )

    loans: list[LoanIn] = Field(min_length=1)


class HistoryResponse(BaseModel):
    imported: int = Field(description="Loans stored and learnt.")
    history: int = Field(description="The policy's imported loans, all imports together.")


class FeedbackResult(BaseModel):
    decision_id: str
    status: FeedbackStatus


class FeedbackResponse(BaseModel):
    results: list[FeedbackResult]


class OutcomeOut(BaseModel):
    repaid: bool
    # service.domain.OutcomeSource but history (an imported loan is not audited); as the
    # deadline_action above is DeadlineAction's: tests/service/test_domain.py holds them equal
    source: Literal["client", "deadline", "bulk"]
    received_at: datetime


class DecisionRecordOut(BaseModel):
    """GET /v1/decisions/{decision_id}: the audit record."""

    decision_id: str
    policy: str
    applicant: Any = Field(
        description="The applicant as sent (schema policies); a vector applicant is its features."
    )
    features: list[float] = Field(description="As the model saw it (encoded, scaled).")
    accept: bool
    p_base: float
    p_decide: float
    exploratory: bool
    pseudo_labelled: bool
    model_version: int
    rule: str | None = None
    reasons: list[dict[str, Any]] = Field(default_factory=list)
    policy_accept: bool | None = None
    state: Literal["rejected", "pending", "resolved", "expired"]  # DecisionState but history
    created_at: datetime
    expired_at: datetime | None
    outcome: OutcomeOut | None


class ErrorItem(BaseModel):
    loc: list[str | int]
    msg: str
    type: str


class ErrorResponse(BaseModel):
    """Every error: FastAPI's validation shape, for 401/404/409/413/422/503 alike."""

    detail: list[ErrorItem]


class Health(BaseModel):
    status: Literal["ok"]


class Readiness(BaseModel):
    status: Literal["ready"]
    policies: int


# -- the dashboard (GET /v1/dashboard...; the page /dashboard draws its charts from these) -------


class DashboardBucket(BaseModel):
    """Consecutive decide batches ``first_batch``..``last_batch`` (1-based), summed.

    A decide batch is the decisions of one decide request. ``repaid``, ``defaulted`` and
    ``reward`` count the outcomes received so far for these batches' decisions, whenever they
    arrived; ``cumulative_reward`` is the reward of every batch up to ``last_batch``.
    """

    first_batch: int
    last_batch: int
    last_at: datetime = Field(description="When the bucket's last batch was decided.")
    decisions: int
    accepted: int
    exploratory: int = Field(description="Accepts the base model would have rejected.")
    accept_rate: float = Field(description="accepted / decisions.")
    pseudo_labelled: int = Field(description="PLOT: applicants given a positive pseudo-label.")
    pseudo_accepted: int = Field(description="PLOT: of those, the ones lent to.")
    outcomes: int = Field(description="Accepted decisions whose outcome was received.")
    pending: int = Field(description="Accepted decisions still awaiting their outcome.")
    expired: int = Field(description="Accepted decisions dropped at their outcome deadline.")
    repaid: int
    defaulted: int
    reward: int = Field(description="repaid - defaulted: +1 per repaid loan, -1 per default.")
    cumulative_reward: int
    model_version: int = Field(description="The highest model version among these batches.")


class PendingAgeOut(BaseModel):
    """Accepted decisions awaiting their outcome, made between these ages (seconds) ago."""

    label: str
    min_age_seconds: float
    max_age_seconds: float | None = Field(description="None: no upper bound.")
    count: int


class LastDecideOut(BaseModel):
    at: datetime
    model_version: int
    seconds: float | None = Field(
        description="The decide's latency in the engine, from its start to its commit (train, "
        "decide, serialise); None for a decide made before the server stored it."
    )


class DashboardPolicySummary(BaseModel):
    """A policy's headline figures (the dashboard's policy list)."""

    name: str
    algorithm: Algorithm
    created_at: datetime
    stats: PolicyStatsOut
    accept_rate: float | None = Field(description="accepted / decisions; None before any.")
    last_decide: LastDecideOut | None


class DashboardOverview(BaseModel):
    policies: list[DashboardPolicySummary]


class PolicyDashboard(DashboardPolicySummary):
    """One policy's dashboard: its figures and the series of its charts, in bounded points."""

    batches: int = Field(description="The policy's decide batches, all of them.")
    points: int = Field(description="The most buckets asked for (the query's 'points').")
    series: list[DashboardBucket] = Field(
        description="At most 'points' buckets of consecutive batches (equal sizes, give or take "
        "one), oldest first."
    )
    pending_by_age: list[PendingAgeOut]
