"""Run the Alembic migrations programmatically (the server does at start-up)."""

from __future__ import annotations

from pathlib import Path

from alembic import command
from alembic.config import Config
from alembic.runtime.migration import MigrationContext
from alembic.script import ScriptDirectory
from sqlalchemy import Engine

from service.db.locks import MIGRATIONS, process_locks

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
    """Create or upgrade the schema of ``engine``'s database to the latest revision; processes
    starting together take turns (the migrations' lock), the later ones find nothing to do."""
    with process_locks(engine).hold([MIGRATIONS]):
        command.upgrade(alembic_config(engine=engine), "head")


def at_head(engine: Engine) -> bool:
    """Whether the database's schema is the latest revision (readiness)."""
    head = ScriptDirectory.from_config(alembic_config()).get_current_head()
    with engine.connect() as connection:
        return MigrationContext.configure(connection).get_current_revision() == head
