"""Alembic environment: the database comes from the caller or from the service's Settings.

Programmatic use (the server at start-up) passes ``config.attributes["engine"]`` (an Engine made
by :func:`service.db.session.create_db_engine`, so SQLite gets its pragmas and BEGIN IMMEDIATE)
or ``config.attributes["url"]``; the ``alembic`` command line falls back to ``PLOT_DATABASE_URL``.
"""

from __future__ import annotations

from logging.config import fileConfig

from alembic import context
from sqlalchemy import Engine

from service.core.config import Settings
from service.db.models import Base
from service.db.session import create_db_engine

config = context.config
target_metadata = Base.metadata

# Only the command line configures logging: the server has its own and must keep it.
if (
    config.config_file_name is not None
    and not config.attributes.get("engine")
    and not (config.attributes.get("url"))
):
    fileConfig(config.config_file_name)


def _url() -> str:
    return config.attributes.get("url") or Settings().database_url


def run_migrations_offline() -> None:
    context.configure(
        url=_url(), target_metadata=target_metadata, literal_binds=True, render_as_batch=True
    )
    with context.begin_transaction():
        context.run_migrations()


def run_migrations_online() -> None:
    engine: Engine | None = config.attributes.get("engine")
    owned = engine is None
    if engine is None:
        engine = create_db_engine(_url())
    try:
        with engine.connect() as connection:
            context.configure(
                connection=connection,
                target_metadata=target_metadata,
                render_as_batch=True,
                # our SQLite engine emits BEGIN itself, so SQLite DDL is transactional too
                transactional_ddl=True,
            )
            with context.begin_transaction():
                context.run_migrations()
    finally:
        if owned:
            engine.dispose()


if context.is_offline_mode():
    run_migrations_offline()
else:
    run_migrations_online()
