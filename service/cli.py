"""``plot-server``: run the decision service with uvicorn.

    plot-server --db sqlite:///plot.db --port 8000
    plot-server --db postgresql+psycopg://... --workers 4

Flags override the ``PLOT_*`` environment settings (see :mod:`service.core.config`). With
``--workers N`` uvicorn runs N processes of the app on one port; they share the database and act
as one (docs/SERVICE.md, "Several processes").
Also runnable as ``python -m service.cli``.
"""

from __future__ import annotations

import argparse
import logging
import os
import signal
import sys
from collections.abc import Sequence
from typing import Any

import uvicorn

from service.core.config import Settings
from service.main import create_app


def parse_args(argv: Sequence[str] | None = None) -> argparse.Namespace:
    parser = argparse.ArgumentParser(prog="plot-server", description=__doc__.split("\n\n")[0])
    parser.add_argument("--db", dest="database_url", help="SQLAlchemy URL (sqlite:///plot.db)")
    parser.add_argument("--host", help="interface to bind (127.0.0.1)")
    parser.add_argument("--port", type=int, help="port (8000)")
    parser.add_argument("--api-key", help="require 'Authorization: Bearer <key>'")
    parser.add_argument(
        "--default-policy", help='JSON, e.g. \'{"name":"default","algorithm":"plot","features":8}\''
    )
    parser.add_argument("--log-level", help="INFO, DEBUG, WARNING...")
    parser.add_argument("--workers", type=int, help="server processes (1)")
    return parser.parse_args(argv)


def main(argv: Sequence[str] | None = None) -> None:
    args = parse_args(argv)
    overrides = {k: v for k, v in vars(args).items() if v is not None}
    settings = Settings(**overrides)
    logging.basicConfig(
        level=settings.log_level.upper(), format="%(asctime)s %(levelname)s %(name)s: %(message)s"
    )
    # access_log=False: the service logs one line per request itself (service.access).
    # SIGTERM: uvicorn stops accepting, finishes the requests in flight, runs the lifespan's
    # shutdown; then the process exits 0.
    common: dict[str, Any] = {
        "host": settings.host,
        "port": settings.port,
        "log_level": settings.log_level.lower(),
        "access_log": False,
    }
    # uvicorn re-raises the signal after its graceful shutdown, into the handler that was there
    # before it: make that an orderly exit 0 (a supervisor reads -15 as a crash).
    signal.signal(signal.SIGTERM, lambda *_: sys.exit(0))
    if settings.workers == 1:
        uvicorn.run(create_app(settings), **common)
        return
    # Each worker process builds its app from the environment: pass the flags on through it.
    os.environ.update({f"PLOT_{k.upper()}": str(v) for k, v in overrides.items()})
    create_app(settings)  # a bad setting fails here, once, not in every worker
    uvicorn.run("service.main:create_app", factory=True, workers=settings.workers, **common)


if __name__ == "__main__":
    main()
