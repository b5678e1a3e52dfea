"""How the protocol loop talks to a policy: in process, or over HTTP to the server."""

from __future__ import annotations

from typing import Any, Protocol

import numpy as np

from service.policies import Decisions, Policy, PostProcessing, post_process


class PolicyClient(Protocol):
    """The calls a lender makes: decide and feedback, and once, at the start, a history import."""

    def decide(self, X: np.ndarray) -> tuple[list[Any], Decisions]:
        """Decisions for a batch, and an id per applicant to report its outcome under."""
        ...

    def feedback(self, ids: list[Any], X: np.ndarray, y: np.ndarray) -> None:
        """Outcomes (``y = 1`` repaid) of accepted applicants ``ids`` (rows ``X``)."""
        ...

    def import_history(self, X: np.ndarray, y: np.ndarray) -> None:
        """A loan book decided before the policy existed: rows ``X`` with outcomes ``y``."""
        ...


class LocalClient:
    """A policy object in this process, used exactly as the server uses it.

    Its decisions go through :func:`service.policies.post_process`, as the server's do.

    Parameters
    ----------
    policy
        The policy to decide and learn with.
    max_exploratory
        The exploration cap, as a server-side policy's ``max_exploratory`` option.
    """

    def __init__(self, policy: Policy, max_exploratory: int | None = None):
        self.policy = policy
        self.post = PostProcessing(max_exploratory=max_exploratory)
        self._next_id = 0

    def decide(self, X: np.ndarray) -> tuple[list[Any], Decisions]:
        decisions = post_process(self.policy.decide(X), self.post)
        ids = list(range(self._next_id, self._next_id + len(X)))
        self._next_id += len(X)
        return ids, decisions

    def feedback(self, ids: list[Any], X: np.ndarray, y: np.ndarray) -> None:
        self.policy.learn(X, y)

    def import_history(self, X: np.ndarray, y: np.ndarray) -> None:
        # what the server's POST /v1/policies/{name}/history does: one learn call, no decision
        self.policy.learn(X, y)


class RecordingClient:
    """Wraps a client and keeps every batch's decisions (for figures and tests)."""

    def __init__(self, client: PolicyClient):
        self.client = client
        self.decisions: list[Decisions] = []

    def decide(self, X: np.ndarray) -> tuple[list[Any], Decisions]:
        ids, decisions = self.client.decide(X)
        self.decisions.append(decisions)
        return ids, decisions

    def feedback(self, ids: list[Any], X: np.ndarray, y: np.ndarray) -> None:
        self.client.feedback(ids, X, y)

    def import_history(self, X: np.ndarray, y: np.ndarray) -> None:
        self.client.import_history(X, y)

    def late_repayer_rate(self, y: np.ndarray, schedule: list[np.ndarray]) -> float:
        """The share of repayers lent to over the last third of the batches of ``schedule``
        (the rows of ``y`` each batch drew; 0 if none came): whether a policy ended up lending
        to those it should."""
        batches = len(schedule)
        last_third = range(batches - batches // 3, batches)
        repayer_accepts = np.concatenate(
            [self.decisions[t].accept[y[schedule[t]] == 1] for t in last_third]
        )
        return float(repayer_accepts.mean()) if len(repayer_accepts) else 0.0
