"""A throwaway PostgreSQL server for the tests: a fresh cluster in a temp dir on a loopback port.

The suite's PostgreSQL runs use it (``tests/conftest.py``): started once per session from the
distribution's binaries (``make test-deps`` installs them when missing), stopped and deleted at
the end. ``PLOT_TEST_POSTGRES_URL`` points the suite at a server of one's own instead. As root
(CI), the cluster runs as the ``postgres`` user the package creates: PostgreSQL refuses root.
Durability is not under test here (the server processes are, not PostgreSQL), so ``fsync`` is
off for speed.
"""

from __future__ import annotations

import glob
import os
import pwd
import shutil
import socket
import subprocess
import tempfile
from collections.abc import Callable
from pathlib import Path


def find_bindir() -> Path | None:
    """Where ``initdb`` and ``pg_ctl`` are: Debian keeps them per version, off the PATH."""
    found = sorted(glob.glob("/usr/lib/postgresql/*/bin/initdb"), reverse=True)
    if found:
        return Path(found[0]).parent
    initdb = shutil.which("initdb")
    return Path(initdb).parent if initdb else None


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


class PostgresCluster:
    """``start()`` a cluster, ``url(database)`` to reach it, ``create_database``, ``stop()``."""

    def __init__(self, bindir: Path):
        self.bindir = bindir
        self.port = _free_port()
        self.root = Path(tempfile.mkdtemp(prefix="plot-pg-"))
        self.data = self.root / "data"
        self._as_user: Callable[[], None] | None = None
        if os.geteuid() == 0:
            user = pwd.getpwnam("postgres")
            os.chown(self.root, user.pw_uid, user.pw_gid)

            def as_postgres() -> None:
                os.setgid(user.pw_gid)
                os.setuid(user.pw_uid)

            self._as_user = as_postgres

    def _run(self, *args: str) -> None:
        subprocess.run(
            [str(self.bindir / args[0]), *args[1:]],
            check=True,
            capture_output=True,
            preexec_fn=self._as_user,  # drops root: initdb and postgres refuse it
            cwd=self.root,
        )

    def start(self) -> PostgresCluster:
        self._run("initdb", "-D", str(self.data), "-A", "trust", "-U", "postgres", "-E", "UTF8")
        options = (
            f"-c listen_addresses=127.0.0.1 -p {self.port} -k {self.root} -c fsync=off "
            "-c max_connections=300"
        )
        self._run(
            "pg_ctl", "-D", str(self.data), "-l", str(self.root / "log"), "-o", options, "-w",
            "start",
        )  # fmt: skip
        return self

    def url(self, database: str = "postgres") -> str:
        return f"postgresql+psycopg://postgres@127.0.0.1:{self.port}/{database}"

    def stop(self) -> None:
        try:
            self._run("pg_ctl", "-D", str(self.data), "-m", "fast", "-w", "stop")
        finally:
            keep = os.environ.get("PLOT_PG_LOG")  # where to keep the server's log, if anywhere
            if keep:
                shutil.copy(self.root / "log", keep)
            shutil.rmtree(self.root, ignore_errors=True)


def create_database(server_url: str, name: str) -> str:
    """A new empty database on the server of ``server_url``; its URL."""
    import sqlalchemy as sa

    engine = sa.create_engine(server_url, isolation_level="AUTOCOMMIT")
    with engine.connect() as connection:
        connection.execute(sa.text(f'CREATE DATABASE "{name}"'))
    engine.dispose()
    return str(sa.engine.make_url(server_url).set(database=name).render_as_string(False))


def drop_database(server_url: str, name: str) -> None:
    import sqlalchemy as sa

    engine = sa.create_engine(server_url, isolation_level="AUTOCOMMIT")
    with engine.connect() as connection:
        connection.execute(sa.text(f'DROP DATABASE IF EXISTS "{name}" WITH (FORCE)'))
    engine.dispose()


def main(argv: list[str]) -> int:
    """``python tests/pg_cluster.py -- COMMAND ...``: run COMMAND with a throwaway cluster up,
    every ``{url}`` in it replaced by the URL of a fresh database there; stop it after."""
    command = argv[argv.index("--") + 1 :] if "--" in argv else argv
    bindir = find_bindir()
    if bindir is None:
        raise SystemExit("PostgreSQL is not installed (make test-deps installs it)")
    cluster = PostgresCluster(bindir).start()
    try:
        url = create_database(cluster.url(), "plot")
        return subprocess.run([part.replace("{url}", url) for part in command]).returncode
    finally:
        cluster.stop()


if __name__ == "__main__":
    import sys

    raise SystemExit(main(sys.argv[1:]))
