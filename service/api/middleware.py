"""Pure-ASGI middleware: the request gate (API key, body size, where the body is parsed), and
per-request logging and metrics."""

from __future__ import annotations

import json
import logging
import time
from collections.abc import Iterator
from typing import Any

from fastapi.dependencies.models import Dependant
from starlette.routing import BaseRoute, Match
from starlette.types import ASGIApp, Message, Receive, Scope, Send

from service.api.deps import check_api_key, require_api_key
from service.core.errors import ServiceError
from service.metrics import ServiceMetrics

access_log = logging.getLogger("service.access")


class RequestGate:
    """What a request must pass before any of its body is parsed.

    1. The API key, for a route that requires it (its dependencies include
       :func:`~service.api.deps.require_api_key`): 401 before the body is read, so a client
       without the key costs no parsing and learns nothing of the body's validity.
    2. The size: 413 when the body exceeds ``max_bytes``, by Content-Length or as it streams in
       (the body is read here, FastAPI reads it whole anyway, and replayed to the app).

    The size limit is also what bounds the time FastAPI then spends parsing and validating the
    body on the event loop (json.loads of an 8 MiB decide body: 0.75 s on the development
    machine). Handing that to a worker thread does not help: json.loads and pydantic's
    validation hold the GIL for the whole call, so the loop waits for them all the same
    (measured: /healthz stalled 0.8 s either way).

    The route's own API-key dependency stays (it declares the scheme in the OpenAPI); both read
    the header with :func:`~service.api.deps.check_api_key`.
    """

    def __init__(self, app: ASGIApp, max_bytes: int):
        self.app = app
        self.max_bytes = max_bytes
        self._needs_key: dict[int, bool] = {}

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        if scope["type"] != "http":
            await self.app(scope, receive, send)
            return
        problem = self._unauthorized(scope)
        if problem is not None:
            await _answer(send, problem.status_code, [p.as_dict() for p in problem.problems])
            return
        for name, value in scope.get("headers", []):
            if name == b"content-length":
                try:
                    declared = int(value)
                except ValueError:
                    declared = 0
                if declared > self.max_bytes:
                    await self._too_large(send)
                    return
        chunks: list[bytes] = []
        size = 0
        while True:
            message = await receive()
            if message["type"] != "http.request":  # the client went away
                await self.app(scope, _replay([message], receive), send)
                return
            chunk = message.get("body", b"")
            size += len(chunk)
            if size > self.max_bytes:
                await self._too_large(send)
                return
            chunks.append(chunk)
            if not message.get("more_body", False):
                break
        body: Message = {"type": "http.request", "body": b"".join(chunks), "more_body": False}
        await self.app(scope, _replay([body], receive), send)

    def _unauthorized(self, scope: Scope) -> ServiceError | None:
        app: Any = scope.get("app")
        settings = getattr(getattr(app, "state", None), "settings", None)
        if settings is None or settings.api_key is None:
            return None
        route = next(
            (r for r in _routes(app.router.routes) if r.matches(scope)[0] == Match.FULL), None
        )
        if route is None:
            return None
        needs = self._needs_key.get(id(route))
        if needs is None:
            dependant = getattr(route, "dependant", None)
            needs = self._needs_key[id(route)] = dependant is not None and _depends_on_key(
                dependant
            )
        if not needs:
            return None
        header = next(
            (v.decode("latin-1") for k, v in scope.get("headers", []) if k == b"authorization"),
            None,
        )
        try:
            check_api_key(settings.api_key, header)
        except ServiceError as error:
            return error
        return None

    async def _too_large(self, send: Send) -> None:
        problem = {
            "loc": ["body"],
            "msg": f"request body exceeds {self.max_bytes} bytes",
            "type": "body_too_large",
        }
        await _answer(send, 413, [problem])


def _routes(routes: list[BaseRoute]) -> Iterator[BaseRoute]:
    """The app's routes, those of included routers flattened (FastAPI >= 0.168 keeps an included
    router as one ``_IncludedRouter`` route whose ``original_router`` holds them; our routers
    carry their prefix in their routes' paths and are included without one)."""
    for route in routes:
        included = getattr(route, "original_router", None)
        if included is not None:
            yield from _routes(included.routes)
        else:
            yield route


def _depends_on_key(dependant: Dependant) -> bool:
    return dependant.call is require_api_key or any(
        _depends_on_key(d) for d in dependant.dependencies
    )


async def _answer(send: Send, status: int, detail: list[Any]) -> None:
    """An error response in the service's shape, sent before the app has read the body."""
    payload = json.dumps({"detail": detail}).encode()
    headers = [
        (b"content-type", b"application/json"),
        (b"content-length", str(len(payload)).encode()),
        (b"connection", b"close"),  # the unread body is still on the connection
    ]
    if status == 401:
        headers.append((b"www-authenticate", b"Bearer"))
    await send({"type": "http.response.start", "status": status, "headers": headers})
    await send({"type": "http.response.body", "body": payload})


def _replay(messages: list[Message], receive: Receive) -> Receive:
    pending = list(messages)

    async def replayed() -> Message:
        if pending:
            return pending.pop(0)
        return await receive()

    return replayed


class RequestLog:
    """One log line per request (method, path, status, ms) and the request metrics.

    The route label is the matched route's template (``/v1/policies/{name}/decide``), so the
    metrics do not grow a series per policy or decision id.
    """

    def __init__(self, app: ASGIApp, metrics: ServiceMetrics):
        self.app = app
        self.metrics = metrics

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        if scope["type"] != "http":
            await self.app(scope, receive, send)
            return
        started = time.perf_counter()
        status = 500

        async def send_with_status(message: Message) -> None:
            nonlocal status
            if message["type"] == "http.response.start":
                status = message["status"]
            await send(message)

        try:
            await self.app(scope, receive, send_with_status)
        finally:
            seconds = time.perf_counter() - started
            route: Any = scope.get("route")
            template = getattr(route, "path", None) or "unmatched"
            self.metrics.observe_request(scope["method"], template, status, seconds)
            access_log.info(
                "%s %s %d %.1fms", scope["method"], scope["path"], status, 1000 * seconds
            )
