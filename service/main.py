"""The app factory: ``create_app(settings)`` builds the FastAPI app of the decision service.

At start-up (lifespan) it upgrades the schema with Alembic, builds the store and the engine, and
creates the default policy if one is configured and missing.
"""

from __future__ import annotations

import logging
from collections.abc import AsyncIterator
from contextlib import asynccontextmanager

import torch
from anyio import to_thread
from fastapi import FastAPI
from pydantic import ValidationError
from starlette.concurrency import run_in_threadpool

from service.api.errors import install_error_handlers
from service.api.middleware import RequestGate, RequestLog
from service.api.routes import dashboard, decisions, feedback, health, policies
from service.core.config import Settings
from service.core.errors import Conflict
from service.db.migrate import upgrade_to_head
from service.db.session import create_db_engine
from service.db.store import Store
from service.engine import DecisionEngine
from service.metrics import ServiceMetrics
from service.params import CostLimits
from service.schemas import PolicyCreate

log = logging.getLogger("service")

DESCRIPTION = """A lending-decision server that learns online who to lend to (PLOT and baselines).

Create a policy, send batches of applicants to **decide**, and send the outcomes of the granted
loans to **feedback** whenever they are known. Errors: `{"detail": [{"loc", "msg", "type"}]}`.
See docs/SERVICE.md for the semantics (restarts, deadlines, concurrency)."""


def parse_default_policy(settings: Settings) -> PolicyCreate | None:
    """The default policy's creation body, or None; a bad one fails start-up, naming why."""
    if settings.default_policy is None:
        return None
    try:
        return PolicyCreate.model_validate_json(settings.default_policy)
    except ValidationError as error:
        raise ValueError(f"invalid default policy (PLOT_DEFAULT_POLICY): {error}") from None


def _start(app: FastAPI, settings: Settings) -> None:
    torch.set_num_threads(settings.torch_threads)
    db = create_db_engine(settings.database_url, settings.sqlite_synchronous, settings.threads)
    upgrade_to_head(db)
    store = Store(db)
    app.state.metrics.pending.read_from(store.pending_by_policy)
    engine = DecisionEngine(
        store,
        app.state.metrics,
        settings.max_batch,
        settings.max_outcomes_per_request,
        max_live=settings.max_live_policies,
        cost_limits=CostLimits.from_settings(settings),
    )
    default = parse_default_policy(settings)
    if default is not None and store.get_policy(default.name) is None:
        try:
            engine.create_policy(default.spec())
            log.info("created the default policy %r", default.name)
        except Conflict:  # another process created it first
            pass
    app.state.db = db
    app.state.store = store
    app.state.engine = engine


def create_app(settings: Settings | None = None) -> FastAPI:
    """Build the app; nothing touches the database until the lifespan starts."""
    settings = settings or Settings()
    logging.getLogger("service").setLevel(settings.log_level.upper())
    parse_default_policy(settings)  # fail now, not at the first request

    @asynccontextmanager
    async def lifespan(app: FastAPI) -> AsyncIterator[None]:
        # the sync routes' thread pool, which the connection pool is sized from
        to_thread.current_default_thread_limiter().total_tokens = settings.threads
        await run_in_threadpool(_start, app, settings)
        try:
            yield
        finally:
            app.state.db.dispose()

    app = FastAPI(
        title="PLOT lending decisions", version="0.1.0", description=DESCRIPTION, lifespan=lifespan
    )
    app.state.settings = settings
    app.state.metrics = ServiceMetrics()
    install_error_handlers(app)
    for module in (policies, decisions, feedback, health):
        app.include_router(module.router)
    app.include_router(dashboard.api)  # GET /v1/dashboard...: the JSON the page draws
    app.include_router(dashboard.pages)  # /dashboard: the page, its login and static files
    app.add_middleware(RequestGate, max_bytes=settings.max_body_bytes)
    app.add_middleware(RequestLog, metrics=app.state.metrics)  # outermost: logs 413s too
    return app
