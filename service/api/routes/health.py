"""GET /healthz (liveness), GET /readyz (readiness) and GET /metrics (Prometheus)."""

from __future__ import annotations

import logging

from fastapi import APIRouter, Response
from fastapi.responses import JSONResponse

from service.api.deps import Authorized, MetricsDep, StoreDep
from service.api.errors import error_body
from service.api.routes.common import errors
from service.metrics import CONTENT_TYPE
from service.schemas import Health, Readiness

router = APIRouter(tags=["operations"])
log = logging.getLogger("service.health")


@router.get("/healthz", response_model=Health)
async def healthz() -> Health:
    """The process is up and its event loop answers (async: never queued behind training)."""
    return Health(status="ok")


@router.get("/readyz", response_model=Readiness, responses={503: {"description": "Not ready"}})
def readyz(store: StoreDep) -> Readiness | JSONResponse:
    """The database answers and its schema is the latest migration (two cheap queries;
    policies are loaded on their first request, not here)."""
    try:
        store.ping()
        current = store.schema_current()
        n = store.count_policies()
    except Exception as error:
        log.warning("not ready: database: %s", type(error).__name__)
        return JSONResponse(
            error_body(["database"], "database unreachable", "not_ready"), status_code=503
        )
    if not current:
        return JSONResponse(
            error_body(["database"], "the schema is not at the latest migration", "not_ready"),
            status_code=503,
        )
    return Readiness(status="ready", policies=n)


@router.get(
    "/metrics",
    dependencies=Authorized,
    response_class=Response,
    responses={200: {"content": {CONTENT_TYPE: {}}}, **errors(401)},
)
def metrics(registry: MetricsDep) -> Response:
    """Prometheus text format: requests, latencies, decisions, accepts, outcomes, pending."""
    return Response(registry.render(), media_type=CONTENT_TYPE)
