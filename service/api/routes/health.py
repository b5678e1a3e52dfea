"""GET /healthz (liveness), GET /readyz (readiness) and GET /metrics (Prometheus)."""

from __future__ import annotations

import logging

from fastapi import APIRouter, Response
from fastapi.responses import JSONResponse

from service.api.deps import Authorized, EngineDep, MetricsDep
from service.api.errors import error_body
from service.metrics import CONTENT_TYPE
from service.schemas import Health, Readiness

router = APIRouter(tags=["operations"])
log = logging.getLogger("service.health")


@router.get("/healthz", response_model=Health)
async def healthz() -> Health:
    """The process is up and its event loop answers (async: never queued behind training)."""
    return Health(status="ok")


@router.get("/readyz", response_model=Readiness, responses={503: {"description": "Not ready"}})
def readyz(engine: EngineDep) -> Readiness | JSONResponse:
    """The database answers and every stored policy is loaded (loading it if need be)."""
    try:
        engine.store.ping()
    except Exception as error:
        log.warning("not ready: database: %s", error)
        return JSONResponse(
            error_body(["database"], f"database unreachable: {error}", "not_ready"), status_code=503
        )
    try:
        engine.load_all()
        n = len(engine.list_policies())
    except Exception as error:
        log.warning("not ready: policies: %s", error)
        return JSONResponse(
            error_body(["policies"], f"a policy cannot be loaded: {error}", "not_ready"),
            status_code=503,
        )
    return Readiness(status="ready", policies=n)


@router.get(
    "/metrics",
    dependencies=Authorized,
    response_class=Response,
    responses={200: {"content": {CONTENT_TYPE: {}}}},
)
def metrics(registry: MetricsDep) -> Response:
    """Prometheus text format: requests, latencies, decisions, accepts, outcomes, pending."""
    return Response(registry.render(), media_type=CONTENT_TYPE)
