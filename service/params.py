"""Hyper-parameter validation of a policy creation request, beside the request bodies
(:mod:`service.schemas`): the algorithm's ``__init__`` signature is the schema.

``PolicyCreate`` checks the body's shape; which ``params`` an algorithm takes, of what types and
within what bounds, depends on the algorithm, so it is checked here, with pydantic too, against
the constructor the policy registry names.
"""

from __future__ import annotations

import typing
from typing import Any

from pydantic import ConfigDict, ValidationError, create_model

from service.core.errors import InvalidInput, Loc, Problem
from service.encoding import FiniteNumber
from service.policies import POLICIES, hyper_parameter_names, make_policy

PARAMS_LOC: Loc = ("body", "params")

# Service-side bounds on hyper-parameters, so a creation request cannot ask for a model that
# would exhaust memory or hang a decide: (low, high), inclusive; None is unbounded.
PARAM_BOUNDS: dict[str, tuple[float | None, float | None]] = {
    "hidden": (1, 4096),
    "batch_size": (1, 4096),
    "steps": (0, 100_000),
    "clone_steps": (0, 100_000),
    "horizon": (0, None),
}
POSITIVE = {"lr", "lam"}


def validate_params(algorithm: str, params: dict[str, Any]) -> dict[str, Any]:
    """Check hyper-parameters against the policy's ``__init__`` signature and types.

    Raises :class:`InvalidInput` naming ``["body", "params", name]`` for an unknown name, a
    value of the wrong type (strict: no bools for numbers, no NaN or infinities) or out of
    bounds, and ``["body", "params"]`` for what the policy's constructor itself refuses.

    Examples
    --------
    >>> validate_params("greedy", {"hidden": 8})
    {'hidden': 8}
    >>> validate_params("greedy", {"hidden": 0})
    Traceback (most recent call last):
    ...
    service.core.errors.InvalidInput: ['body', 'params', 'hidden']: must be in [1, 4096]
    """
    allowed = hyper_parameter_names(algorithm)
    unknown = [name for name in params if name not in allowed]
    if unknown:
        raise InvalidInput(
            [
                Problem(
                    (*PARAMS_LOC, name),
                    f"unknown parameter for {algorithm}; allowed: {allowed}",
                    "unknown_parameter",
                )
                for name in unknown
            ]
        )
    hints = typing.get_type_hints(POLICIES[algorithm].__init__)
    fields: dict[str, Any] = {}
    for name in allowed:
        # float parameters: finite numbers only (an unbounded PLOT radius is null, its default)
        fields[name] = (_finite(hints.get(name, Any)), None)
    model = create_model(f"{algorithm}_params", __config__=ConfigDict(strict=True), **fields)
    try:
        model.model_validate(params)
    except ValidationError as error:
        raise InvalidInput(
            [Problem((*PARAMS_LOC, *e["loc"]), e["msg"], e["type"]) for e in error.errors()]
        ) from None
    problems = []
    for name, value in params.items():
        low, high = PARAM_BOUNDS.get(name, (None, None))
        if value is None or isinstance(value, str):
            continue
        if (low is not None and value < low) or (high is not None and value > high):
            problems.append(
                Problem((*PARAMS_LOC, name), f"must be in [{low}, {high}]", "out_of_range")
            )
        if name in POSITIVE and not value > 0:
            problems.append(Problem((*PARAMS_LOC, name), "must be > 0", "out_of_range"))
    if problems:
        raise InvalidInput(problems)
    try:
        make_policy(algorithm, 1, **params)
    except (ValueError, TypeError) as error:
        raise InvalidInput(Problem(PARAMS_LOC, str(error), "invalid_parameters")) from None
    return dict(params)


def _finite(kind: Any) -> Any:
    if kind is float:
        return FiniteNumber
    args = typing.get_args(kind)
    if args and float in args:  # float | None
        return FiniteNumber | None
    return kind
