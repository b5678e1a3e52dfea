"""Hard rules: a lender's conditions an applicant must meet, which no model may override.

A rule is ``{"name", "field" (schema policies) | "feature" (vector policies: a column index),
"op", "value"}``. Ops: ``>=``, ``>``, ``<=``, ``<`` and ``==``, ``!=`` on numbers;
``==``, ``!=`` on a categorical field's categories; ``in``, ``not_in`` with a list of values of
the field's kind. An applicant passes a rule when ``applicant[field] <op> value`` holds; one who
fails any rule is rejected whatever the model says (:func:`first_failing`), never exploratory,
never pseudo-labelled, never trained on. Rules may name any schema field, model inputs or not.

Examples
--------
>>> schema = {"fields": [{"name": "age", "type": "numeric"},
...                      {"name": "job", "type": "categorical", "categories": ["a", "b"]}]}
>>> rules = validate_rules([{"name": "adult", "field": "age", "op": ">=", "value": 18},
...                         {"name": "no-b", "field": "job", "op": "!=", "value": "b"}], schema, 3)
>>> first_failing(rules, [{"age": 30, "job": "a"}, {"age": 16, "job": "b"},
...                      {"age": 40, "job": "b"}])
[None, 'adult', 'no-b']
"""

from __future__ import annotations

import math
import operator
from collections.abc import Callable, Sequence
from typing import Any

from service.core.errors import InvalidInput, Problem

ORDERING: dict[str, Callable[[Any, Any], bool]] = {
    ">=": operator.ge,
    ">": operator.gt,
    "<=": operator.le,
    "<": operator.lt,
}
EQUALITY: dict[str, Callable[[Any, Any], bool]] = {"==": operator.eq, "!=": operator.ne}
MEMBERSHIP: dict[str, Callable[[Any, Any], bool]] = {
    "in": lambda x, values: x in values,
    "not_in": lambda x, values: x not in values,
}
OPS = {**ORDERING, **EQUALITY, **MEMBERSHIP}
MAX_RULES = 64


def _is_number(value: Any) -> bool:
    return isinstance(value, int | float) and not isinstance(value, bool) and math.isfinite(value)


def _in(categories: list[str]) -> Callable[[Any], bool]:
    return lambda value: isinstance(value, str) and value in categories


def validate_rules(
    rules: Sequence[dict[str, Any]], schema: dict[str, Any] | None, n_features: int
) -> list[dict[str, Any]]:
    """The rules as stored, or :class:`InvalidInput` naming ``["body", "rules", i, key]`` for
    an unknown field or feature, an unknown op, a value of the wrong kind (a string for a
    numeric field, a category the field does not have, an ordering op on a categorical field),
    or two rules of one name."""
    problems: list[Problem] = []
    names: set[str] = set()
    fields = {f["name"]: f for f in schema["fields"]} if schema is not None else {}
    if len(rules) > MAX_RULES:
        raise InvalidInput(Problem(("body", "rules"), f"at most {MAX_RULES} rules", "too_long"))
    for i, rule in enumerate(rules):
        loc = ("body", "rules", i)

        def bad(key: str, message: str, kind: str = "invalid_rule", at: tuple = loc) -> None:
            problems.append(Problem((*at, key), message, kind))

        if rule["name"] in names:
            bad("name", f"two rules are named {rule['name']!r}")
        names.add(rule["name"])
        op = rule["op"]
        categories: list[str] | None = None
        if schema is not None:
            if "field" not in rule or "feature" in rule:
                bad("field", "a schema policy's rule names a 'field' (not a 'feature')")
                continue
            field = fields.get(rule["field"])
            if field is None:
                bad("field", f"no field {rule['field']!r} in the policy's schema")
                continue
            if field["type"] == "categorical":
                categories = list(field["categories"])
                if op in ORDERING:
                    bad("op", f"{op!r} does not apply to a categorical field")
                    continue
        else:
            feature = rule.get("feature")
            if "field" in rule or not isinstance(feature, int) or isinstance(feature, bool):
                bad("feature", "a vector policy's rule names a 'feature' (a column index)")
                continue
            if not 0 <= feature < n_features:
                bad("feature", f"feature must be in 0..{n_features - 1}")
                continue
        value = rule["value"]
        wanted = "one of the field's categories" if categories is not None else "a finite number"
        kinds = _is_number if categories is None else _in(categories)
        if op in MEMBERSHIP:
            if not isinstance(value, list) or not value or not all(kinds(v) for v in value):
                bad("value", f"{op!r} takes a non-empty list of values, each {wanted}")
        elif not kinds(value):
            bad("value", f"the value must be {wanted}")
    if problems:
        raise InvalidInput(problems)
    return [dict(rule) for rule in rules]


def first_failing(rules: Sequence[dict[str, Any]], applicants: Sequence[Any]) -> list[str | None]:
    """Per applicant (validated: a dict of the schema or a vector), the name of the first rule
    it fails, or None."""
    failing: list[str | None] = []
    for applicant in applicants:
        name = None
        for rule in rules:
            key = rule["field"] if "field" in rule else rule["feature"]
            if not OPS[rule["op"]](applicant[key], rule["value"]):
                name = rule["name"]
                break
        failing.append(name)
    return failing
