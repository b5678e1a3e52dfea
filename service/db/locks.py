"""Locks that serialise the work on one policy across server processes.

Every request that changes a policy (decide, feedback, history) holds its policy's lock from
before it reads the stored state until after it commits, so any number of processes on one
database act as one (see :mod:`service.live` for what happens inside the lock):

- PostgreSQL: a session-level advisory lock, ``pg_advisory_lock(NAMESPACE, policy_id)``, on a
  connection of its own in autocommit mode (no transaction stays open while a policy trains).
  The server holding it may die: PostgreSQL releases the lock with the connection.
- a SQLite file: an exclusive ``flock`` on ``<database>.locks/<policy_id>``, which works for the
  processes of one machine (the only ones that can share a SQLite file); the kernel releases it
  when the process dies.
- an in-memory SQLite database (tests): one process only, nothing to lock across.

Key 0 is the migrations' lock: processes starting together upgrade the schema one at a time.
"""

from __future__ import annotations

import fcntl
import logging
import os
from collections.abc import Iterator, Sequence
from contextlib import AbstractContextManager, ExitStack, contextmanager
from pathlib import Path
from typing import Protocol

from sqlalchemy import Engine, text
from sqlalchemy.exc import DBAPIError

# The first key of PostgreSQL's two-key advisory locks: leaves other keys to other applications.
NAMESPACE = 0x504C4F54  # "PLOT"
MIGRATIONS = 0
log = logging.getLogger("service.locks")


class ProcessLocks(Protocol):
    """Exclusive locks on integer keys, shared by every process on the database."""

    def hold(self, keys: Sequence[int]) -> AbstractContextManager[None]:
        """Hold every key's lock for the block (taken in the given order)."""
        ...


class AdvisoryLocks:
    """PostgreSQL advisory locks (one connection per block, returned to the pool after)."""

    def __init__(self, engine: Engine):
        self._engine = engine.execution_options(isolation_level="AUTOCOMMIT")

    @contextmanager
    def hold(self, keys: Sequence[int]) -> Iterator[None]:
        with self._engine.connect() as connection:
            taken: list[int] = []
            try:
                for key in keys:
                    connection.execute(
                        text("SELECT pg_advisory_lock(:ns, :key)"), {"ns": NAMESPACE, "key": key}
                    )
                    taken.append(key)
                yield
            finally:
                try:
                    for key in reversed(taken):
                        connection.execute(
                            text("SELECT pg_advisory_unlock(:ns, :key)"),
                            {"ns": NAMESPACE, "key": key},
                        )
                except DBAPIError:  # the connection is gone, and with it the locks: the
                    # request's own outcome (committed or not) is what the client must hear
                    log.warning("advisory lock connection lost before unlock", exc_info=True)


class FileLocks:
    """``flock`` on one file per key in ``directory`` (created if need be)."""

    def __init__(self, directory: Path):
        self._directory = directory
        directory.mkdir(parents=True, exist_ok=True)

    @contextmanager
    def hold(self, keys: Sequence[int]) -> Iterator[None]:
        with ExitStack() as stack:
            for key in keys:
                # a new open file description per hold: flock then also excludes the other
                # threads of this process, not only other processes
                fd = os.open(self._directory / f"{key}.lock", os.O_RDWR | os.O_CREAT, 0o600)
                stack.callback(os.close, fd)
                fcntl.flock(fd, fcntl.LOCK_EX)
            yield


class NoLocks:
    """For a database no other process can open (in-memory SQLite)."""

    @contextmanager
    def hold(self, keys: Sequence[int]) -> Iterator[None]:
        yield


def process_locks(engine: Engine) -> ProcessLocks:
    """The locks that fit ``engine``'s database."""
    url = engine.url
    if url.get_backend_name() == "postgresql":
        return AdvisoryLocks(engine)
    if url.get_backend_name() == "sqlite":
        database = url.database
        if not database or database == ":memory:" or database.startswith("file::memory:"):
            return NoLocks()
        return FileLocks(Path(f"{os.path.abspath(database)}.locks"))
    raise ValueError(
        f"no cross-process policy lock for {url.get_backend_name()!r}: use PostgreSQL or SQLite"
    )
