"""The lending controls of a replay (issue 10, docs/SERVICE.md): the flags, the policy they
create, the applicants they send, and what the replay measures of them. No HTTP here.

Flags of ``python -m simulator replay`` (:class:`simulator.replay.ReplayArgs`):

- ``--rules FILE``: a JSON list of hard rules in the API's form,
  ``[{"name": "adult", "field": "age", "op": ">=", "value": 25}]``, given at policy creation.
- ``--exploration-budget max_accepts=5,max_expected_loss=2.0,window_batches=10``: any of the
  three keys, comma-separated ``key=value`` (the API's ``exploration_budget``).
- ``--monitor FIELD`` (repeatable, or comma-separated): a field whose outcomes by group the
  replay fetches at the end (``GET /v1/policies/{name}/groups``) into its results;
  ``--monitor-edges FIELD=E1,E2,...`` gives a numeric field's bucket edges (else the server's 10
  buckets of equal width).
- ``--shadow incumbent``: the policy is created in shadow mode and every decide carries the
  decisions of the ``--start incumbent`` scenario's scorecard (:mod:`simulator.incumbent`).

**Named fields.** Rules and monitored fields name applicants' fields, so with ``--rules`` or
``--monitor`` the replay creates a *schema* policy instead of a vector one
(:func:`applicant_form`). Its input fields are the data set's encoded columns as numeric fields
``x0 .. x{d-1}`` with ``"mean": 0, "std": 1``: the server's encoding ``(x - 0) / 1`` hands the
model exactly the float32 vectors a vector policy gets, so the controls change nothing but what
they control. After them come the raw columns (``Dataset.raw``) that a rule or ``--monitor``
names, declared ``"input": false``: numeric columns as numeric fields, the others as categorical
fields with every category of the data set. They are stored with each decision and never given
to the model, so ``age`` (the raw years) can be ruled on and ``sex`` monitored while the model
sees only ``x0..``. A rule or monitored field is a raw column (``age``, ``sex``) or an encoded
one (``x3``). Without those two flags (``--exploration-budget``, ``--shadow`` alone) the policy
stays a vector policy.

**Reward in shadow mode.** A shadow policy lends nothing: the lender's loans are the
incumbent's. So the record's ``reward``, ``regret`` and ``accept_rate`` are those of the loans
made, the incumbent's decisions (``reward`` equals ``incumbent_reward``), and only those loans'
outcomes are reported to the server (it trains on them). What the policy would have done is in
``shadow`` (the server's stats: agreement, and among the incumbent's loans with an outcome, the
repay rates of those the policy would have accepted and rejected) and in
``shadow_policy_reward``: the reward of the policy's own decisions (``policy_accept``) counted
with the data set's labels, which only a simulation knows (a lender never sees the outcome of a
loan it did not grant).
"""

from __future__ import annotations

import json
import math
import re
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from simulator.datasets import Dataset

BUDGET_KEYS: dict[str, type] = {
    "max_accepts": int,
    "max_expected_loss": float,
    "window_batches": int,
}
RULE_OPS = (">=", ">", "<=", "<", "==", "!=", "in", "not_in")
RULE_KEYS = ("name", "field", "op", "value")
SHADOW_SOURCES = ("incumbent",)
ENCODED = re.compile(r"x(0|[1-9][0-9]*)")


class ControlsError(ValueError):
    """A control that cannot apply to this replay (a field the data set lacks, a rule the server
    refused): the message says which and why."""


def parse_budget(text: str) -> dict[str, Any]:
    """``--exploration-budget``: comma-separated ``key=value`` of the API's budget.

    Examples
    --------
    >>> parse_budget("max_accepts=5,max_expected_loss=2.0,window_batches=10")
    {'max_accepts': 5, 'max_expected_loss': 2.0, 'window_batches': 10}
    >>> parse_budget("max_expected_loss=1.5")
    {'max_expected_loss': 1.5}
    >>> parse_budget("max_loss=1")
    Traceback (most recent call last):
    ...
    ValueError: unknown key 'max_loss' (keys: max_accepts, max_expected_loss, window_batches)
    """
    budget: dict[str, Any] = {}
    keys = ", ".join(BUDGET_KEYS)
    for part in text.split(","):
        key, equals, value = (s.strip() for s in part.partition("="))
        if not equals or not key or not value:
            raise ValueError(f"{part.strip()!r} is not key=value (keys: {keys})")
        if key not in BUDGET_KEYS:
            raise ValueError(f"unknown key {key!r} (keys: {keys})")
        if key in budget:
            raise ValueError(f"{key} given twice")
        kind = BUDGET_KEYS[key]
        try:
            number = kind(value)
        except ValueError:
            what = "an integer" if kind is int else "a number"
            raise ValueError(f"{key} must be {what}, got {value!r}") from None
        if not math.isfinite(number) or number < (1 if key == "window_batches" else 0):
            bound = ">= 1" if key == "window_batches" else "finite and >= 0"
            raise ValueError(f"{key} must be {bound}, got {value!r}")
        budget[key] = number
    return budget


def read_rules(path: str) -> list[dict[str, Any]]:
    """``--rules FILE``: the file's JSON list of rules, each ``{"name", "field", "op",
    "value"}`` (checked for form here; the server checks them against the schema)."""
    try:
        text = Path(path).read_text()
    except OSError as error:
        raise ValueError(f"cannot read {path}: {error.strerror or error}") from None
    try:
        rules = json.loads(text)
    except json.JSONDecodeError as error:
        raise ValueError(f"{path} is not JSON: {error}") from None
    example = '[{"name": "adult", "field": "age", "op": ">=", "value": 25}]'
    if not isinstance(rules, list) or not rules:
        raise ValueError(f"{path} must hold a non-empty JSON list of rules, e.g. {example}")
    for i, rule in enumerate(rules):
        where = f"{path}: rule {i}"
        if not isinstance(rule, dict):
            raise ValueError(f"{where} is not an object like {example[1:-1]}")
        if "feature" in rule:
            raise ValueError(
                f"{where}: the replay's rules name a 'field' (a raw column, or x<i> for "
                f"encoded column i), not a 'feature'"
            )
        missing = [key for key in RULE_KEYS if key not in rule]
        unknown = sorted(set(rule) - set(RULE_KEYS))
        if missing or unknown:
            raise ValueError(
                f"{where}: "
                + "; ".join(
                    ([f"lacks {', '.join(missing)}"] if missing else [])
                    + ([f"unknown keys {', '.join(unknown)}"] if unknown else [])
                )
                + f" (a rule is {example[1:-1]})"
            )
        if not isinstance(rule["name"], str) or not isinstance(rule["field"], str):
            raise ValueError(f"{where}: 'name' and 'field' must be strings")
        if rule["op"] not in RULE_OPS:
            raise ValueError(f"{where}: unknown op {rule['op']!r} (ops: {', '.join(RULE_OPS)})")
    return rules


def parse_edges(text: str) -> tuple[str, list[float]]:
    """``--monitor-edges FIELD=E1,E2,...``: a numeric field's ascending bucket edges.

    Examples
    --------
    >>> parse_edges("age=25,40")
    ('age', [25.0, 40.0])
    """
    name, equals, values = (s.strip() for s in text.partition("="))
    if not equals or not name or not values:
        raise ValueError(f"{text!r} is not FIELD=E1,E2,... (e.g. age=25,40)")
    try:
        edges = [float(v) for v in values.split(",")]
    except ValueError:
        raise ValueError(f"{text!r}: the edges must be numbers") from None
    if not all(math.isfinite(e) for e in edges) or edges != sorted(set(edges)):
        raise ValueError(f"{text!r}: the edges must be finite and strictly ascending")
    return name, edges


def parse_shadow(text: str) -> str:
    """``--shadow``: who decides beside the shadow policy (only ``incumbent`` exists)."""
    if text not in SHADOW_SOURCES:
        raise ValueError(f"must be one of {', '.join(SHADOW_SOURCES)}, got {text!r}")
    return text


@dataclass(frozen=True)
class Controls:
    """What the flags ask for (empty: a plain replay, unchanged)."""

    rules: list[dict[str, Any]] = field(default_factory=list)
    exploration_budget: dict[str, Any] | None = None
    monitor: list[str] = field(default_factory=list)
    edges: dict[str, list[float]] = field(default_factory=dict)
    shadow: bool = False

    @classmethod
    def from_flags(
        cls,
        rules: list[dict[str, Any]] | None,
        exploration_budget: dict[str, Any] | None,
        monitor: Sequence[str],
        monitor_edges: Sequence[tuple[str, list[float]]],
        shadow: str | None,
    ) -> Controls:
        """From the parsed flags: ``monitor`` items may be comma-separated lists."""
        names = [n.strip() for item in monitor for n in item.split(",")]
        if any(not n for n in names):
            raise ControlsError(f"--monitor: an empty field name in {list(monitor)}")
        edges = dict(monitor_edges)
        if len(edges) != len(monitor_edges):
            raise ControlsError("--monitor-edges: a field given twice")
        unmonitored = sorted(set(edges) - set(names))
        if unmonitored:
            raise ControlsError(f"--monitor-edges names {unmonitored}, not given to --monitor")
        return cls(
            list(rules or []),
            exploration_budget,
            list(dict.fromkeys(names)),
            edges,
            shadow is not None,
        )

    @property
    def active(self) -> bool:
        """Whether any control is asked for."""
        return bool(self.rules or self.exploration_budget is not None or self.monitor) or (
            self.shadow
        )

    @property
    def named_fields(self) -> bool:
        """Whether the policy must be a schema policy (rules and groups name fields)."""
        return bool(self.rules or self.monitor)

    def policy_body(self) -> dict[str, Any]:
        """The keys they add to ``POST /v1/policies`` (beside ``schema``, see
        :func:`applicant_form`)."""
        body: dict[str, Any] = {}
        if self.rules:
            body["rules"] = self.rules
        if self.exploration_budget is not None:
            body["exploration_budget"] = self.exploration_budget
        if self.shadow:
            body["mode"] = "shadow"
        return body

    def describe(self) -> dict[str, Any]:
        """The settings as a run's record keeps them."""
        return {
            "rules": self.rules,
            "exploration_budget": self.exploration_budget,
            "monitor": self.monitor,
            "monitor_edges": self.edges,
            "mode": "shadow" if self.shadow else "live",
            "applicants": "schema" if self.named_fields else "vector",
        }


@dataclass(frozen=True)
class ApplicantForm:
    """How a schema policy's applicants travel: encoded columns ``x<i>``, then raw columns.

    Attributes
    ----------
    schema
        The policy's ``schema`` (module docstring).
    raw_fields
        The raw columns it carries (not model inputs), in the data set's column order.
    """

    schema: dict[str, Any]
    raw_fields: list[str]
    _inputs: list[str]
    _raw: dict[str, list[Any]]

    def applicants(self, X: np.ndarray, rows: np.ndarray) -> list[dict[str, Any]]:
        """The JSON objects of data set rows ``rows`` (``X`` = their encoded features)."""
        raw = [[self._raw[name][r] for name in self.raw_fields] for r in rows.tolist()]
        return [
            {
                **dict(zip(self._inputs, x, strict=True)),
                **dict(zip(self.raw_fields, v, strict=True)),
            }
            for x, v in zip(X.tolist(), raw, strict=True)
        ]

    def numeric(self, name: str) -> bool:
        """Whether the schema's field ``name`` is numeric."""
        return any(f["name"] == name and f["type"] == "numeric" for f in self.schema["fields"])


def applicant_form(dataset: Dataset, controls: Controls) -> ApplicantForm:
    """The schema policy for ``dataset`` that carries the fields ``controls`` name.

    Raises
    ------
    ControlsError
        A named field is neither ``x<i>`` (``i < d``) nor a raw column of the data set (or the
        data set has no raw columns), a raw numeric column has missing values, or edges are
        given for a categorical field.
    """
    d = dataset.n_features
    raw = dataset.raw if dataset.raw is not None else pd.DataFrame(index=pd.RangeIndex(0))
    clash = [c for c in raw.columns if ENCODED.fullmatch(str(c))]
    if clash:
        raise ControlsError(f"{dataset.name}: raw columns {clash} clash with the encoded x<i>")
    wanted = [("--monitor", name) for name in controls.monitor]
    wanted += [(f"--rules (rule {rule['name']!r})", rule["field"]) for rule in controls.rules]
    for flag, name in wanted:
        match = ENCODED.fullmatch(name)
        if match and int(match.group(1)) < d:
            continue
        if name not in raw.columns:
            columns = ", ".join(map(str, raw.columns)) if len(raw.columns) else "none"
            raise ControlsError(
                f"{flag}: {dataset.name} has no field {name!r}; its raw columns: {columns}; "
                f"its encoded columns: x0..x{d - 1}"
            )
    named = {name for _, name in wanted}
    raw_fields = [str(c) for c in raw.columns if c in named]
    inputs = [f"x{i}" for i in range(d)]
    fields: list[dict[str, Any]] = [
        {"name": name, "type": "numeric", "mean": 0.0, "std": 1.0} for name in inputs
    ]
    values: dict[str, list[Any]] = {}
    for name in raw_fields:
        column = raw[name]
        if pd.api.types.is_numeric_dtype(column):
            if column.isna().any():
                raise ControlsError(f"{dataset.name}: the raw column {name!r} has missing values")
            fields.append({"name": name, "type": "numeric", "input": False})
            values[name] = [float(v) for v in column.to_numpy(np.float64)]
        else:
            categories = sorted(set(column.astype(str)))
            fields.append(
                {"name": name, "type": "categorical", "categories": categories, "input": False}
            )
            values[name] = column.astype(str).tolist()
    form = ApplicantForm({"fields": fields}, raw_fields, inputs, values)
    for name in controls.edges:
        if not form.numeric(name):
            raise ControlsError(f"--monitor-edges: {name!r} is not a numeric field")
    return form


def window_spend(per_batch: Sequence[tuple[int, float]], window: int) -> dict[str, float]:
    """The most exploration spent in any ``window`` consecutive batches (each batch's
    exploratory accepts and their expected loss, the sum of 1 - p_base).

    Examples
    --------
    >>> window_spend([(2, 1.0), (0, 0.0), (1, 0.3), (1, 0.2)], 2)
    {'max_window_accepts': 2, 'max_window_expected_loss': 1.0}
    """
    accepts = np.array([a for a, _ in per_batch], float)
    losses = np.array([loss for _, loss in per_batch], float)
    kernel = np.ones(max(1, window))
    summed = lambda v: np.convolve(v, kernel)[: len(v)] if len(v) else np.zeros(1)  # noqa: E731
    return {
        "max_window_accepts": int(summed(accepts).max()),
        "max_window_expected_loss": round(float(summed(losses).max()), 9),
    }
