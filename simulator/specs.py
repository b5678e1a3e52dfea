"""Policy specs on the command line: ``algorithm[:name=value...]`` plus global ``--param``s."""

from __future__ import annotations

import json
import math
from typing import Any

from service.policies import ALGORITHMS, hyper_parameter_names


def parse_value(text: str) -> Any:
    """``"0.1"`` -> 0.1, ``"8"`` -> 8, ``"true"`` -> True, ``"inf"`` -> inf, else the string."""
    lowered = text.strip().lower()
    if lowered in ("inf", "infinity", "+inf"):
        return math.inf
    if lowered in ("none", "null"):
        return None
    try:
        return json.loads(lowered)
    except json.JSONDecodeError:
        return text.strip()


def parse_assignments(items: list[str]) -> dict[str, Any]:
    """``["epsilon=0.2", "steps=50"]`` -> ``{"epsilon": 0.2, "steps": 50}``."""
    params: dict[str, Any] = {}
    for item in items:
        name, sep, value = item.partition("=")
        if not sep or not name.strip():
            raise ValueError(f"expected name=value, got {item!r}")
        params[name.strip()] = parse_value(value)
    return params


def parse_policy(spec: str, global_params: dict[str, Any]) -> tuple[str, dict[str, Any]]:
    """``"plot:decide_with=selected"`` -> ``("plot", {..global that plot takes.., decide_with})``.

    A global ``--param`` applies to every policy that takes a parameter of that name.
    """
    algorithm, *assignments = spec.split(":")
    if algorithm not in ALGORITHMS:
        raise ValueError(f"unknown policy {algorithm!r}; choose from {sorted(ALGORITHMS)}")
    accepted = set(hyper_parameter_names(algorithm))
    params = {k: v for k, v in global_params.items() if k in accepted}
    params.update(parse_assignments(assignments))
    return algorithm, params


def check_global_params(global_params: dict[str, Any], algorithms: list[str]) -> None:
    """A ``--param`` that none of the chosen policies takes is a typo: say so."""
    taken = set().union(*(hyper_parameter_names(a) for a in algorithms))
    unused = sorted(set(global_params) - taken)
    if unused:
        raise ValueError(f"--param {unused} is taken by none of the policies {algorithms}")
