"""The SQLAlchemy engine factory, with SQLite set up for a concurrent, durable server."""

from __future__ import annotations

from typing import Any

from sqlalchemy import Engine, create_engine, event
from sqlalchemy.engine import make_url
from sqlalchemy.orm import Session, sessionmaker

# Execution option read by the 'begin' hook: "IMMEDIATE" for writers, "DEFERRED" for readers.
BEGIN_MODE = "plot_sqlite_begin"


def is_sqlite(url: str) -> bool:
    return make_url(url).get_backend_name() == "sqlite"


def create_db_engine(url: str, sqlite_synchronous: str = "FULL", threads: int = 40) -> Engine:
    """An engine for ``url``; SQLite gets WAL, a busy timeout, foreign keys and BEGIN IMMEDIATE.

    Why BEGIN IMMEDIATE: with pysqlite's default deferred BEGIN, a transaction that reads and
    then writes must upgrade its lock, and if another writer got there first SQLite fails at once
    with SQLITE_BUSY (the busy timeout does not apply to an upgrade). Taking the write lock at
    BEGIN makes concurrent writers queue on the busy timeout instead. The recipe is SQLAlchemy's
    ("Serializable isolation / Savepoints / Transactional DDL" for pysqlite): disable pysqlite's
    own transaction handling and emit BEGIN ourselves. Read-only sessions use a deferred BEGIN
    (WAL readers never block the writer). PostgreSQL is used as SQLAlchemy gives it.
    """
    # At most two connections per worker thread (its policy's lock, one transaction) and a few
    # for the async routes; never a bound parameter (applicant data) in an error or a log line.
    options: dict[str, Any] = {"hide_parameters": True}
    if make_url(url).database not in (None, "", ":memory:"):
        options.update(pool_size=threads, max_overflow=threads + 4)
    if not is_sqlite(url):
        # A backend whose client died while it waited (on a policy's lock, say) notices within
        # a second instead of when its wait ends; a transaction left idle is ended after 60 s.
        checks = (
            "-c client_connection_check_interval=1000 -c idle_in_transaction_session_timeout=60000"
        )
        return create_engine(url, pool_pre_ping=True, connect_args={"options": checks}, **options)

    engine = create_engine(url, connect_args={"check_same_thread": False, "timeout": 30}, **options)

    @event.listens_for(engine, "connect")
    def _on_connect(dbapi_connection: Any, _record: Any) -> None:
        dbapi_connection.isolation_level = None  # we emit BEGIN ourselves (below)
        cursor = dbapi_connection.cursor()
        cursor.execute("PRAGMA journal_mode=WAL")
        cursor.execute(f"PRAGMA synchronous={sqlite_synchronous}")
        cursor.execute("PRAGMA busy_timeout=30000")
        cursor.execute("PRAGMA foreign_keys=ON")
        cursor.close()

    @event.listens_for(engine, "begin")
    def _on_begin(connection: Any) -> None:
        mode = connection.get_execution_options().get(BEGIN_MODE, "IMMEDIATE")
        # Straight to the driver: this runs for every transaction, and SQLAlchemy's execution
        # path (events, an execution context) costs several times the statement itself.
        connection.connection.driver_connection.execute(f"BEGIN {mode}")

    return engine


def writer_sessions(engine: Engine) -> sessionmaker[Session]:
    """Sessions for transactions that write (SQLite: BEGIN IMMEDIATE)."""
    return sessionmaker(engine, expire_on_commit=False)


def reader_sessions(engine: Engine) -> sessionmaker[Session]:
    """Sessions for read-only transactions (SQLite: a deferred BEGIN, a WAL snapshot)."""
    return sessionmaker(
        engine.execution_options(**{BEGIN_MODE: "DEFERRED"}), expire_on_commit=False
    )
