"""A batch decided under the lender's controls: hard rules, the policy, the post-processing,
the exploration budget, the reasons, and in shadow mode the incumbent's decisions.

No HTTP, no SQL: the engine reads what the budget has spent from the store and passes it in.

1. applicants failing a rule (:mod:`service.rules`) are set aside: rejected, never shown to the
   policy (so never accepted, exploratory or pseudo-labelled; never lent to, never trained on);
2. the policy decides the others (it retrains first), then ``max_exploratory``
   (:func:`~service.policies.post_process`), then the budget (:mod:`service.budget`);
3. every rejection gets its reasons: the rule it failed, or the inputs that lowered the base
   model's score (:mod:`service.reasons`; none before the model has data);
4. in shadow mode the lender's decision is the incumbent's: ``accept`` is the incumbent's,
   ``policy_accept`` the policy's (after 1-2, without the budget: a shadow lends nothing), and
   nothing is exploratory (the lender did not explore).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from service.budget import Spent, cap_exploration
from service.domain import PolicyMode, PolicyRecord
from service.encoding import feature_groups
from service.policies import Decisions, Policy, PostProcessing, post_process
from service.reasons import explain, reference_applicant
from service.rules import first_failing


@dataclass(frozen=True)
class ControlledBatch:
    """The lender's decisions of a batch, with each applicant's failing rule and reasons."""

    decisions: Decisions
    rule: list[str | None]
    reasons: list[list[dict[str, Any]]]
    policy_accept: np.ndarray | None  # shadow mode only


def decide_batch(
    policy: Policy,
    X: np.ndarray,
    applicants: Sequence[Any],
    record: PolicyRecord,
    spent: Spent,
    incumbent: Sequence[bool] | None = None,
) -> ControlledBatch:
    """Decide ``X`` (the encoded ``applicants``) as the module describes."""
    n = len(X)
    rule: list[str | None] = first_failing(record.rules, applicants) if record.rules else [None] * n
    allowed = np.array([name is None for name in rule], bool)
    chosen = None
    if allowed.any():
        chosen = post_process(
            policy.decide(X[allowed]), PostProcessing(max_exploratory=record.max_exploratory)
        )
        if record.exploration_budget is not None and record.mode == PolicyMode.LIVE:
            chosen = cap_exploration(chosen, record.exploration_budget, spent)
    if chosen is not None and allowed.all():
        decisions = chosen
    else:  # rule failures: rejected, with the (just trained) base model's probability
        decisions = _rejects(policy, X)
        if chosen is not None:
            decisions = _merge(decisions, chosen, allowed)
    reasons: list[list[dict[str, Any]]] = [
        [{"rule": name}] if name is not None else [] for name in rule
    ]
    model_rejects = np.flatnonzero(~decisions.accept & allowed)
    if len(model_rejects) and policy.model_version > 0:
        groups = feature_groups(record.n_features, record.schema)
        reference = reference_applicant(policy.labelled_mean(), groups, record.schema is not None)
        for i, why in zip(
            model_rejects,
            explain(
                policy.base_logits,
                X[model_rejects],
                groups,
                reference,
                occluded=policy.occluded_base_logits,
            ),
            strict=True,
        ):
            reasons[i] = why
    if record.mode == PolicyMode.SHADOW:
        granted = np.asarray(incumbent, bool)
        lender = Decisions(
            granted,
            decisions.p_base,
            decisions.p_decide,
            np.zeros(n, bool),
            decisions.pseudo_labelled,
        )
        return ControlledBatch(lender, rule, reasons, decisions.accept)
    return ControlledBatch(decisions, rule, reasons, None)


def _rejects(policy: Policy, X: np.ndarray) -> Decisions:
    """Everyone rejected, with the base model's probability (0.5 before it has trained)."""
    if policy.model_version > 0:
        p = policy.predict_proba(X).astype(np.float64)
    else:
        p = np.full(len(X), 0.5)
    no = np.zeros(len(X), bool)
    return Decisions(no, p, p.copy(), no.copy(), no.copy())


def _merge(base: Decisions, chosen: Decisions, rows: np.ndarray) -> Decisions:
    """``base`` with the ``rows`` (a mask) replaced by ``chosen``, in order."""
    fields = {}
    for name in ("accept", "p_base", "p_decide", "exploratory", "pseudo_labelled"):
        merged = getattr(base, name).copy()
        merged[rows] = getattr(chosen, name)
        fields[name] = merged
    return Decisions(**fields)
