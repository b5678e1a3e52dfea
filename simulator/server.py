"""Spawn the decision server as a subprocess, on a free port, and wait until it answers.

The one way the replay (``--spawn``), the crash test and the service benchmark start a real
``python -m service.cli``: over a process boundary, so the simulator still reaches the server
only over HTTP.
"""

from __future__ import annotations

import contextlib
import socket
import subprocess
import sys
import time
from collections.abc import Iterator, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import IO

import httpx


@dataclass(frozen=True)
class Server:
    """A spawned server: its process and its base URL."""

    process: subprocess.Popen[bytes]
    url: str


def free_port() -> int:
    """A TCP port on 127.0.0.1 that nothing listens on (now)."""
    with socket.socket() as sock:
        sock.bind(("127.0.0.1", 0))
        return sock.getsockname()[1]


@contextlib.contextmanager
def spawn_server(
    database_url: str,
    extra_args: Sequence[str] = (),
    env: Mapping[str, str] | None = None,
    cwd: Path | str | None = None,
    log_path: Path | None = None,
    timeout_s: float = 60.0,
) -> Iterator[Server]:
    """``python -m service.cli --db database_url`` on a free port, until the block ends.

    Parameters
    ----------
    database_url
        The server's database (``--db``).
    extra_args
        More ``plot-server`` flags (``--api-key``, ``--default-policy``, ...).
    env, cwd
        The subprocess's environment (default: this one's) and working folder.
    log_path
        Where its output goes (appended); None: this process's stdout and stderr.
    timeout_s
        How long to wait for ``GET /healthz`` to answer 200 (start-up runs the migrations).

    Yields
    ------
    server
        Once ``/healthz`` answers. On leaving the block the server is terminated if it still
        runs (killed if it does not stop within 30 s).

    Raises
    ------
    RuntimeError
        The server exited or did not answer in time (with its log, if it has one).
    """
    port = free_port()
    command = [sys.executable, "-m", "service.cli", "--db", database_url]
    command += ["--port", str(port), "--log-level", "warning", *extra_args]
    with contextlib.ExitStack() as stack:
        log: IO[bytes] | None = None
        if log_path is not None:
            log = stack.enter_context(open(log_path, "ab"))
        process = subprocess.Popen(
            command,
            cwd=cwd,
            env=None if env is None else dict(env),
            stdout=log,
            stderr=subprocess.STDOUT if log is not None else None,
        )
    server = Server(process, f"http://127.0.0.1:{port}")
    try:
        _wait_healthy(server, timeout_s, log_path)
        yield server
    finally:
        if process.poll() is None:
            process.terminate()
            try:
                process.wait(timeout=30)
            except subprocess.TimeoutExpired:
                process.kill()
                process.wait()


def _wait_healthy(server: Server, timeout_s: float, log_path: Path | None) -> None:
    deadline = time.monotonic() + timeout_s
    while True:
        if server.process.poll() is not None:
            log = f":\n{log_path.read_text()}" if log_path is not None else ""
            raise RuntimeError(f"the server exited with code {server.process.returncode}{log}")
        with contextlib.suppress(httpx.TransportError):
            if httpx.get(f"{server.url}/healthz", timeout=1).status_code == 200:
                return
        if time.monotonic() > deadline:
            raise RuntimeError(f"the server did not answer on {server.url} in {timeout_s:.0f} s")
        time.sleep(0.05)
