"""Shared fixtures: small data for policy tests, and a PostgreSQL server for the database tests.

Plain helpers (not fixtures) live in importable modules: ``policies/policy_helpers.py``,
``api/api_helpers.py``."""

from __future__ import annotations

import os
import uuid
from collections.abc import Iterator

import numpy as np
import pytest
from pg_cluster import PostgresCluster, create_database, drop_database, find_bindir


@pytest.fixture
def two_blobs() -> tuple[np.ndarray, np.ndarray]:
    """400 points in 3-D: y = 1 where the first coordinate is positive."""
    rng = np.random.default_rng(7)
    X = rng.standard_normal((400, 3)).astype(np.float32)
    return X, (X[:, 0] > 0).astype(np.int64)


@pytest.fixture(scope="session")
def postgres_server() -> Iterator[str]:
    """The URL of a PostgreSQL server's maintenance database: ``PLOT_TEST_POSTGRES_URL``, or a
    throwaway cluster started here (``pg_cluster``) and stopped at the end of the session.
    Without PostgreSQL installed the test is skipped, but in CI (``CI=true``) it fails."""
    given = os.environ.get("PLOT_TEST_POSTGRES_URL")
    if given:
        yield given
        return
    bindir = find_bindir()
    if bindir is None:
        message = "PostgreSQL is not installed (make test-deps installs it)"
        if os.environ.get("CI", "").lower() == "true":
            pytest.fail(message)
        pytest.skip(message)
    cluster = PostgresCluster(bindir).start()
    try:
        yield cluster.url()
    finally:
        cluster.stop()


@pytest.fixture
def postgres_url(postgres_server: str) -> Iterator[str]:
    """A fresh, empty database on the test server for one test, dropped after it."""
    name = f"plot_test_{uuid.uuid4().hex[:12]}"
    url = create_database(postgres_server, name)
    try:
        yield url
    finally:
        drop_database(postgres_server, name)
