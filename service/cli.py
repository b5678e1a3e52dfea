"""``plot-server``: run the decision service with uvicorn.

    plot-server --db sqlite:///plot.db --port 8000

Flags override the ``PLOT_*`` environment settings (see :mod:`service.core.config`).
Also runnable as ``python -m service.cli``.
"""

from __future__ import annotations

import argparse
import logging
from collections.abc import Sequence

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
    return parser.parse_args(argv)


def main(argv: Sequence[str] | None = None) -> None:
    args = parse_args(argv)
    overrides = {k: v for k, v in vars(args).items() if v is not None}
    settings = Settings(**overrides)
    logging.basicConfig(
        level=settings.log_level.upper(), format="%(asctime)s %(levelname)s %(name)s: %(message)s"
    )
    app = create_app(settings)
    # access_log=False: the service logs one line per request itself (service.access).
    uvicorn.run(
        app,
        host=settings.host,
        port=settings.port,
        log_level=settings.log_level.lower(),
        access_log=False,
    )


if __name__ == "__main__":
    main()
