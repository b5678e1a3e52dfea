"""Online lending policies: PLOT and its baselines, with no HTTP or SQL in them.

Every policy is a :class:`~service.policies.base.Policy`: ``decide(X) -> Decisions`` and
``learn(X, y)``. :func:`make_policy` builds one by algorithm name, from ``ALGORITHMS``:

- ``POLICIES``, the project's own: MLP-based, checkpointable, servable over HTTP;
- ``PEERS``, baselines backed by other libraries (Vowpal Wabbit, the optional ``[peers]`` extra):
  in process only (the simulator), they cannot checkpoint, so the server must not offer them.
"""

from __future__ import annotations

import inspect
from typing import Any

from service.policies.base import (
    Decisions,
    Policy,
    PostProcessing,
    limit_exploration,
    post_process,
)
from service.policies.egreedy import EpsilonGreedy
from service.policies.greedy import Greedy
from service.policies.neural_linucb import NeuralLinUCB
from service.policies.neuralucb import NeuralUCB
from service.policies.plot import PLOT
from service.policies.plot_paper import PaperPLOT
from service.policies.vw_base import VWPolicy
from service.policies.vw_epsilon import VWEpsilon
from service.policies.vw_squarecb import VWSquareCB

POLICIES: dict[str, type[Policy]] = {
    "plot": PLOT,
    "plot_paper": PaperPLOT,
    "greedy": Greedy,
    "egreedy": EpsilonGreedy,
    "neuralucb": NeuralUCB,
    "neural_linucb": NeuralLinUCB,
}
PEERS: dict[str, type[VWPolicy]] = {
    "vw_squarecb": VWSquareCB,
    "vw_epsilon": VWEpsilon,
}
ALGORITHMS: dict[str, type[Policy]] = {**POLICIES, **PEERS}


def hyper_parameter_names(algorithm: str) -> list[str]:
    """The hyper-parameters ``algorithm`` takes (its ``__init__`` arguments but n_features)."""
    init = inspect.signature(ALGORITHMS[algorithm].__init__).parameters
    return [name for name in init if name not in ("self", "n_features")]


def make_policy(algorithm: str, n_features: int, **params: Any) -> Policy:
    """Build a policy by name; unknown algorithms or hyper-parameters raise ``ValueError``."""
    if algorithm not in ALGORITHMS:
        raise ValueError(f"unknown algorithm {algorithm!r}; choose from {sorted(ALGORITHMS)}")
    allowed = hyper_parameter_names(algorithm)
    unknown = sorted(set(params) - set(allowed))
    if unknown:
        raise ValueError(f"unknown parameter(s) {unknown} for {algorithm}; allowed: {allowed}")
    return ALGORITHMS[algorithm](n_features, **params)


__all__ = [
    "ALGORITHMS",
    "PEERS",
    "POLICIES",
    "Decisions",
    "Policy",
    "PostProcessing",
    "hyper_parameter_names",
    "limit_exploration",
    "make_policy",
    "post_process",
]
