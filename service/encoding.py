"""From applicants as clients send them (vectors or JSON objects) to the rows a policy sees.

A policy has either a bare feature count (applicants are lists of that many numbers) or a schema of
named fields. Categorical fields are one-hot encoded in the order their categories are listed.
Numeric fields are standardised, ``(x - mean) / std``: with the statistics given in the schema, or,
if a field has none, with the mean and (population) standard deviation of that field over the
applicants of the policy's FIRST decide request (a zero std becomes 1). Those computed statistics
are then frozen and stored with the policy, so the model always sees the same scaling: re-fitting
them later would shift every input under a model trained on the old scale.

A field declared ``"input": false`` (e.g. a protected attribute kept for monitoring outcomes by
group) is validated and stored with the decision like the others, but never encoded: the model
never sees it, and it takes no column.
"""

from __future__ import annotations

import copy
from dataclasses import dataclass
from typing import Annotated, Any, Literal

import numpy as np
from pydantic import (
    AllowInfNan,
    ConfigDict,
    Field,
    Strict,
    TypeAdapter,
    ValidationError,
    create_model,
)

from service.core.errors import InvalidInput, Loc, Problem

FiniteNumber = Annotated[float, Strict(), AllowInfNan(False)]
"""A JSON number that is not NaN or +-Infinity; a bool or a numeric string is refused."""

APPLICANTS_LOC: Loc = ("body", "applicants")


def is_input(field: dict[str, Any]) -> bool:
    """Whether the model sees the field (``"input": false`` fields are only stored)."""
    return bool(field.get("input", True))


def schema_width(schema: dict[str, Any]) -> int:
    """The number of encoded features a schema gives: 1 per numeric, 1 per category, of the
    input fields."""
    return sum(
        1 if f["type"] == "numeric" else len(f["categories"])
        for f in schema["fields"]
        if is_input(f)
    )


@dataclass(frozen=True)
class FeatureGroup:
    """One input of the model, by name, and its encoded columns."""

    name: str
    columns: list[int]
    categorical: bool = False  # a categorical field's one-hot columns


def feature_groups(n_features: int, schema: dict[str, Any] | None) -> list[FeatureGroup]:
    """The encoded columns of each input: a schema's input fields in order (a categorical
    field's one-hot columns together), or ``x<i>`` per column of a vector."""
    if schema is None:
        return [FeatureGroup(f"x{i}", [i]) for i in range(n_features)]
    groups, column = [], 0
    for field in schema["fields"]:
        if not is_input(field):
            continue
        categorical = field["type"] == "categorical"
        width = len(field["categories"]) if categorical else 1
        groups.append(FeatureGroup(field["name"], list(range(column, column + width)), categorical))
        column += width
    return groups


@dataclass(frozen=True)
class EncodedBatch:
    """A batch as the policy sees it, and the schema to store if statistics were just frozen."""

    X: np.ndarray
    frozen_schema: dict[str, Any] | None = None


def _problems_from(error: ValidationError, prefix: Loc) -> list[Problem]:
    return [Problem((*prefix, *e["loc"]), e["msg"], e["type"]) for e in error.errors()]


class ApplicantEncoder:
    """Validates and encodes one policy's applicants. Pure: ``encode`` changes nothing.

    Parameters
    ----------
    n_features
        The policy's input dimension.
    schema
        ``{"fields": [{"name", "type": "numeric", "mean"?, "std"?} |
        {"name", "type": "categorical", "categories": [...]}]}``, or None for bare vectors.
    """

    def __init__(self, n_features: int, schema: dict[str, Any] | None = None):
        self.n_features = n_features
        self.schema = copy.deepcopy(schema)
        if schema is None:
            row = Annotated[list[FiniteNumber], Field(min_length=n_features, max_length=n_features)]
            self._adapter: TypeAdapter[Any] = TypeAdapter(list[row])
            return
        if schema_width(schema) != n_features:
            raise ValueError("the schema does not give n_features columns")
        # Field names may be any string ("loan amount", "class"): aliases carry them, so the
        # errors' loc names the field exactly as the client spelt it.
        fields: dict[str, Any] = {}
        for i, field in enumerate(schema["fields"]):
            kind: Any = FiniteNumber
            if field["type"] == "categorical":
                kind = Literal[tuple(field["categories"])]
            fields[f"f{i}"] = (kind, Field(alias=field["name"]))
        model = create_model(
            "Applicant", __config__=ConfigDict(extra="forbid", strict=True), **fields
        )
        self._adapter = TypeAdapter(list[model])

    @property
    def needs_statistics(self) -> bool:
        """Whether some numeric field still waits for the first batch's statistics."""
        return self.schema is not None and any(
            f["type"] == "numeric" and f.get("mean") is None and is_input(f)
            for f in self.schema["fields"]
        )

    def encode(self, applicants: list[Any]) -> EncodedBatch:
        """Validate ``applicants`` against the policy and encode them.

        Raises :class:`InvalidInput` naming each bad field (``["body", "applicants", 3, "age"]``)
        for a missing or unknown field, an unknown category, a string for a number, a number for
        a category, NaN or infinities, or a wrong vector length.
        """
        try:
            rows = self._adapter.validate_python(applicants)
        except ValidationError as error:
            raise InvalidInput(_problems_from(error, APPLICANTS_LOC)) from None
        if self.schema is None:
            X = np.asarray(rows, dtype=np.float64).reshape(len(rows), self.n_features)
            self._check_float32_range(X, lambda j: j)
            return EncodedBatch(X.astype(np.float32))

        fields = self.schema["fields"]
        frozen: dict[str, Any] | None = None
        if self.needs_statistics:
            frozen = copy.deepcopy(self.schema)
            for i, field in enumerate(frozen["fields"]):
                if field["type"] == "numeric" and field.get("mean") is None and is_input(field):
                    seen = np.array([getattr(row, f"f{i}") for row in rows], dtype=np.float64)
                    std = float(seen.std())
                    field["mean"] = float(seen.mean())
                    field["std"] = std if std > 0 and np.isfinite(std) else 1.0
            fields = frozen["fields"]

        X = np.zeros((len(rows), self.n_features), dtype=np.float64)
        column, names = 0, []
        for i, field in enumerate(fields):
            if not is_input(field):
                continue
            values = [getattr(row, f"f{i}") for row in rows]
            if field["type"] == "numeric":
                X[:, column] = (np.asarray(values, dtype=np.float64) - field["mean"]) / field["std"]
                names.append(field["name"])
                column += 1
            else:
                index = {category: k for k, category in enumerate(field["categories"])}
                X[np.arange(len(rows)), [column + index[v] for v in values]] = 1.0
                names.extend([field["name"]] * len(index))
                column += len(index)
        self._check_float32_range(X, lambda j: names[j])
        return EncodedBatch(X.astype(np.float32), frozen)

    @staticmethod
    def _check_float32_range(X: np.ndarray, name_of: Any) -> None:
        # A finite float64 can still overflow float32 (1e300), or scale to one that does.
        bad = ~np.isfinite(X) | (np.abs(X) > np.finfo(np.float32).max)
        if bad.any():
            rows, cols = np.nonzero(bad)
            raise InvalidInput(
                [
                    Problem(
                        (*APPLICANTS_LOC, int(r), name_of(int(c))),
                        "value out of range for float32 (after scaling)",
                        "value_out_of_range",
                    )
                    for r, c in zip(rows.tolist(), cols.tolist(), strict=True)
                ]
            )
