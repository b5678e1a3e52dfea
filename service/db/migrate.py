"""Run the Alembic migrations programmatically (the server does at start-up)."""

from __future__ import annotations

from pathlib import Path

from alembic import command
from alembic.config import Config
from sqlalchemy import Engine

SERVICE_DIR = Path(__file__).resolve().parent.parent


def alembic_config(engine: Engine | None = None, url: str | None = None) -> Config:
    config = Config(str(SERVICE_DIR / "alembic.ini"))
    config.set_main_option("script_location", str(SERVICE_DIR / "migrations"))
    if engine is not None:
        config.attributes["engine"] = engine
    if url is not None:
        config.attributes["url"] = url
    return config


def upgrade_to_head(engine: Engine) -> None:
    """Create or upgrade the schema of ``engine``'s database to the latest revision."""
    command.upgrade(alembic_config(engine=engine), "head")
