"""Exception handlers: one error shape everywhere, FastAPI's validation shape.

``{"detail": [{"loc": [...], "msg": "...", "type": "..."}]}`` for 422 as FastAPI makes it (less
"input" and "ctx", which may hold NaN and could not be encoded as JSON), and the same list for
401, 404, 409, 413 and 503, with ``loc`` naming the offending field or item.
"""

from __future__ import annotations

import logging
from typing import Any

from fastapi import FastAPI, Request
from fastapi.exceptions import RequestValidationError
from fastapi.responses import JSONResponse
from sqlalchemy.exc import SQLAlchemyError
from starlette.exceptions import HTTPException as StarletteHTTPException

from service.core.errors import ServiceError, Unauthorized

log = logging.getLogger("service.errors")

_HTTP_TYPES = {404: "not_found", 405: "method_not_allowed", 401: "unauthorized"}


def error_body(loc: list[Any], msg: str, type_: str) -> dict[str, Any]:
    return {"detail": [{"loc": loc, "msg": msg, "type": type_}]}


async def _validation(_request: Request, exc: RequestValidationError) -> JSONResponse:
    detail = [{"loc": list(e["loc"]), "msg": e["msg"], "type": e["type"]} for e in exc.errors()]
    return JSONResponse({"detail": detail}, status_code=422)


async def _service(_request: Request, exc: ServiceError) -> JSONResponse:
    headers = {"WWW-Authenticate": "Bearer"} if isinstance(exc, Unauthorized) else None
    return JSONResponse(
        {"detail": [p.as_dict() for p in exc.problems]},
        status_code=exc.status_code,
        headers=headers,
    )


async def _http(_request: Request, exc: StarletteHTTPException) -> JSONResponse:
    type_ = _HTTP_TYPES.get(exc.status_code, "http_error")
    return JSONResponse(
        error_body(["path"] if exc.status_code in (404, 405) else [], str(exc.detail), type_),
        status_code=exc.status_code,
        headers=exc.headers,
    )


async def _database(request: Request, exc: SQLAlchemyError) -> JSONResponse:
    log.error("database error on %s %s: %s", request.method, request.url.path, exc)
    return JSONResponse(
        error_body([], "database unavailable: the request was not carried out", "database_error"),
        status_code=503,
    )


async def _internal(request: Request, exc: Exception) -> JSONResponse:
    log.exception("unhandled error on %s %s", request.method, request.url.path, exc_info=exc)
    return JSONResponse(error_body([], "internal server error", "internal_error"), status_code=500)


def install_error_handlers(app: FastAPI) -> None:
    app.add_exception_handler(RequestValidationError, _validation)  # type: ignore[arg-type]
    app.add_exception_handler(ServiceError, _service)  # type: ignore[arg-type]
    app.add_exception_handler(StarletteHTTPException, _http)  # type: ignore[arg-type]
    app.add_exception_handler(SQLAlchemyError, _database)  # type: ignore[arg-type]
    app.add_exception_handler(Exception, _internal)
