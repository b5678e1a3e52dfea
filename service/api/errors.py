"""Exception handlers: one error shape everywhere, FastAPI's validation shape.

``{"detail": [{"loc": [...], "msg": "...", "type": "..."}]}`` for 422 as FastAPI makes it (less
"input" and "ctx", which may hold NaN and could not be encoded as JSON), and the same list for
401, 404, 409, 413 and 503, with ``loc`` naming the offending field or item.

Database errors: only a database that cannot be reached or used (connection refused or lost, a
pool timeout, a lock that never came) is a 503, which monitors count as an outage and clients
retry. An error the request's data caused (a constraint it broke, a value the database refuses)
is the client's: 409 or 422, never retried as is. Validation should make those unreachable; the
mapping is the safety net. The log line of a database error names the error's class and the
route, never its SQL parameters or message (they hold applicant data).
"""

from __future__ import annotations

import logging
from typing import Any

from fastapi import FastAPI, Request
from fastapi.exceptions import RequestValidationError
from fastapi.responses import JSONResponse
from sqlalchemy import exc as sa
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


# What FastAPI's body parser raises, besides json.JSONDecodeError (already a 422 json_invalid):
# a ValueError for invalid UTF-8 (UnicodeDecodeError) or an integer of more than 4300 digits,
# a RecursionError for nesting deeper than the parser's recursion limit. It wraps them in a 400.
_UNPARSABLE = {
    UnicodeDecodeError: "the body is not valid UTF-8",
    RecursionError: "the JSON is nested too deeply",
    ValueError: "the JSON holds a value Python's parser refuses (e.g. an integer over 4300 digits)",
}


def _unparsable(exc: StarletteHTTPException) -> str | None:
    """Why the body could not be parsed, if that is what this 400 is."""
    cause = exc.__cause__
    if exc.status_code != 400 or cause is None:
        return None
    return next((msg for kind, msg in _UNPARSABLE.items() if isinstance(cause, kind)), None)


async def _http(_request: Request, exc: StarletteHTTPException) -> JSONResponse:
    unparsable = _unparsable(exc)
    if unparsable is not None:  # the documented malformed-body answer, as for broken JSON
        return JSONResponse(error_body(["body"], unparsable, "json_invalid"), status_code=422)
    type_ = _HTTP_TYPES.get(exc.status_code, "http_error")
    return JSONResponse(
        error_body(["path"] if exc.status_code in (404, 405) else [], str(exc.detail), type_),
        status_code=exc.status_code,
        headers=exc.headers,
    )


_Answer = tuple[int, list[Any], str, str]  # status, loc, type, message
_UNAVAILABLE: _Answer = (503, [], "database_error", "database unavailable")
# (error class, (status, loc, type, message)), the first that matches; a class not here is a bug
# of ours (a ProgrammingError, a NotSupportedError...): 500.
_DATABASE_ERRORS: list[tuple[type[sa.SQLAlchemyError], _Answer]] = [
    # the connection: refused, lost, timed out, no connection free in the pool, the server's own
    # failure
    (sa.DisconnectionError, _UNAVAILABLE),
    (sa.TimeoutError, _UNAVAILABLE),
    (sa.InterfaceError, _UNAVAILABLE),
    (sa.OperationalError, _UNAVAILABLE),
    (sa.InternalError, _UNAVAILABLE),
    # the request's data: a constraint it broke, a value the database refuses (PostgreSQL: a NUL
    # in a string, an integer out of range)
    (sa.IntegrityError, (409, ["body"], "conflict", "the request conflicts with what is stored")),
    (sa.DataError, (422, ["body"], "invalid_value", "a value is refused by the database")),
]
_BUG: _Answer = (500, [], "internal_error", "internal server error")


async def _database(request: Request, exc: sa.SQLAlchemyError) -> JSONResponse:
    status, loc, type_, msg = next(
        (answer for kind, answer in _DATABASE_ERRORS if isinstance(exc, kind)), _BUG
    )
    # One line, without str(exc): SQLAlchemy's message carries the statement's parameters and
    # the driver's message may quote a value (applicant data).
    orig = getattr(exc, "orig", None)
    log.error(
        "database error on %s %s: %s%s -> %d",
        request.method,
        request.url.path,
        type(exc).__name__,
        f" ({type(orig).__module__}.{type(orig).__name__})" if orig is not None else "",
        status,
    )
    return JSONResponse(
        error_body(loc, f"{msg}: the request was not carried out", type_), status_code=status
    )


async def _internal(request: Request, exc: Exception) -> JSONResponse:
    log.exception("unhandled error on %s %s", request.method, request.url.path, exc_info=exc)
    return JSONResponse(error_body([], "internal server error", "internal_error"), status_code=500)


def install_error_handlers(app: FastAPI) -> None:
    app.add_exception_handler(RequestValidationError, _validation)  # type: ignore[arg-type]
    app.add_exception_handler(ServiceError, _service)  # type: ignore[arg-type]
    app.add_exception_handler(StarletteHTTPException, _http)  # type: ignore[arg-type]
    app.add_exception_handler(sa.SQLAlchemyError, _database)  # type: ignore[arg-type]
    app.add_exception_handler(Exception, _internal)
