"""Fixtures of the API tests: real apps on real databases, driven over httpx.

No mocks: every test talks HTTP to :func:`service.main.create_app`'s app (TestClient is httpx)
or to a real uvicorn subprocess. A test that takes ``client`` or ``open_app`` runs twice: on a
SQLite file under tmp_path and on a fresh database of a real PostgreSQL server (the session's
``postgres_server``); one that also takes ``db_path`` reads the SQLite file back with sqlite3
and runs on SQLite only. Helpers are in ``api_helpers.py``.
"""

from __future__ import annotations

import inspect
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Any

import pytest
from api_helpers import TestClient

from service.core.config import Settings
from service.main import create_app

BACKENDS = ("sqlite", "postgresql")


def pytest_generate_tests(metafunc: pytest.Metafunc) -> None:
    """Every app test on both backends, but those that read the SQLite file (``db_path``)."""
    if "backend" in metafunc.fixturenames:
        sqlite_only = "db_path" in inspect.signature(metafunc.function).parameters
        metafunc.parametrize("backend", BACKENDS[:1] if sqlite_only else BACKENDS)


@pytest.fixture
def db_path(tmp_path: Path) -> Path:
    return tmp_path / "plot.db"


@pytest.fixture
def database_url(backend: str, db_path: Path, request: pytest.FixtureRequest) -> str:
    """The test's database: the SQLite file ``db_path``, or a fresh PostgreSQL database."""
    if backend == "sqlite":
        return f"sqlite:///{db_path}"
    return str(request.getfixturevalue("postgres_url"))


@pytest.fixture
def open_app(database_url: str) -> Callable[..., Any]:
    """``with open_app(**settings) as client:`` a fresh app (lifespan run) on the test's
    database (the same one each time: a restart); ``path`` opens another SQLite file."""

    @contextmanager
    def _open(path: Path | None = None, **overrides: Any) -> Iterator[TestClient]:
        url = f"sqlite:///{path}" if path is not None else database_url
        with TestClient(create_app(Settings(database_url=url, **overrides))) as client:
            yield client

    return _open


@pytest.fixture
def client(open_app: Callable[..., Any]) -> Iterator[TestClient]:
    with open_app() as c:
        yield c
