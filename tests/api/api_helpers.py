"""Helpers of the API tests (a module of its own, not conftest: ``tests/conftest.py`` is also
imported as ``conftest``, so ``from conftest import ...`` could find the wrong one)."""

from __future__ import annotations

import re
import sqlite3
import warnings
from pathlib import Path
from typing import Any

import numpy as np

with warnings.catch_warnings():  # starlette asks for httpx2; TestClient is still httpx-based
    warnings.filterwarnings("ignore", message="Using `httpx` with `starlette.testclient`")
    from fastapi.testclient import TestClient

# Small, fast models: the tests are about the service, not the learning.
FAST = {"steps": 5, "hidden": 8}
FAST_CLONE = {"clone_steps": 10}  # PLOT only


def create_policy(
    client: TestClient,
    name: str = "p",
    *,
    features: int | None = 3,
    params: dict[str, Any] | None = None,
    **extra: Any,
) -> dict[str, Any]:
    algorithm = extra.pop("algorithm", "plot")
    fast = {**FAST, **FAST_CLONE} if algorithm == "plot" else FAST
    body: dict[str, Any] = {
        "name": name,
        "algorithm": algorithm,
        "params": {**fast, **(params or {})},
        **extra,
    }
    if features is not None and "schema" not in extra:
        body["features"] = features
    response = client.post("/v1/policies", json=body)
    assert response.status_code == 201, response.text
    return response.json()


def decide(client: TestClient, applicants: Any, name: str = "p") -> list[dict[str, Any]]:
    response = client.post(f"/v1/policies/{name}/decide", json={"applicants": applicants})
    assert response.status_code == 200, response.text
    return response.json()["decisions"]


def feedback(client: TestClient, outcomes: list[tuple[str, bool]]) -> list[dict[str, Any]]:
    response = client.post(
        "/v1/feedback", json={"outcomes": [{"decision_id": d, "repaid": r} for d, r in outcomes]}
    )
    assert response.status_code == 200, response.text
    return response.json()["results"]


def label(x: list[float]) -> bool:
    """The ground truth of the tests: repaid iff the features sum to more than 0."""
    return float(np.sum(x)) > 0


def applicants(rng: np.random.Generator, n: int, d: int = 3) -> list[list[float]]:
    return np.round(rng.normal(size=(n, d)), 4).tolist()


def db_dump(path: Path) -> str:
    """Every row of every table, as SQL text (a second connection: sees what is committed)."""
    with sqlite3.connect(path) as connection:
        return "\n".join(connection.iterdump())


def table_counts(path: Path) -> dict[str, int]:
    with sqlite3.connect(path) as connection:
        return {
            t: connection.execute(f"SELECT count(*) FROM {t}").fetchone()[0]
            for t in ("policies", "decisions", "outcomes", "checkpoints")
        }


def metric_samples(text: str, name: str) -> list[tuple[dict[str, str], float]]:
    """The samples of metric ``name`` in a Prometheus text exposition: (labels, value)."""
    samples = []
    for line in text.splitlines():
        if line.startswith(name + "{") or line.startswith(name + " "):
            labels = dict(re.findall(r'(\w+)="([^"]*)"', line.split(" ")[0]))
            samples.append((labels, float(line.rsplit(" ", 1)[1])))
    return samples
