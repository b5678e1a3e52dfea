"""Fixtures of the API tests: real apps on real SQLite files under tmp_path, driven over httpx.

No mocks: every test talks HTTP to :func:`service.main.create_app`'s app (TestClient is httpx)
or to a real uvicorn subprocess, and reads the database file back with sqlite3. Helpers are in
``api_helpers.py``.
"""

from __future__ import annotations

from collections.abc import Callable, Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Any

import pytest
from api_helpers import TestClient

from service.core.config import Settings
from service.main import create_app


@pytest.fixture
def db_path(tmp_path: Path) -> Path:
    return tmp_path / "plot.db"


@pytest.fixture
def open_app(db_path: Path) -> Callable[..., Any]:
    """``with open_app(**settings) as client:`` a fresh app (lifespan run) on ``db_path``."""

    @contextmanager
    def _open(path: Path | None = None, **overrides: Any) -> Iterator[TestClient]:
        settings = Settings(database_url=f"sqlite:///{path or db_path}", **overrides)
        with TestClient(create_app(settings)) as client:
            yield client

    return _open


@pytest.fixture
def client(open_app: Callable[..., Any]) -> Iterator[TestClient]:
    with open_app() as c:
        yield c
