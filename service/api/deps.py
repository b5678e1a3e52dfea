"""FastAPI dependencies: the app's settings, engine and store, and the API-key check.

All are ``async def`` although none awaits: FastAPI runs a plain ``def`` dependency in its thread
pool, and a decide resolved four of them, four thread hand-offs per request for a few attribute
reads.
"""

from __future__ import annotations

import hmac
from typing import Annotated

from fastapi import Depends, Request
from fastapi.security import HTTPAuthorizationCredentials, HTTPBearer
from fastapi.security.utils import get_authorization_scheme_param

from service.core.config import Settings
from service.core.errors import Problem, Unauthorized
from service.db.store import Store
from service.engine import DecisionEngine
from service.metrics import ServiceMetrics


async def get_settings(request: Request) -> Settings:
    return request.app.state.settings


async def get_engine(request: Request) -> DecisionEngine:
    return request.app.state.engine


async def get_store(request: Request) -> Store:
    return request.app.state.store


async def get_metrics(request: Request) -> ServiceMetrics:
    return request.app.state.metrics


SettingsDep = Annotated[Settings, Depends(get_settings)]
EngineDep = Annotated[DecisionEngine, Depends(get_engine)]
StoreDep = Annotated[Store, Depends(get_store)]
MetricsDep = Annotated[ServiceMetrics, Depends(get_metrics)]

# auto_error=False: we answer 401 ourselves, in the service's error shape. Declaring the scheme
# puts an "Authorize" button on /docs.
_bearer = HTTPBearer(auto_error=False, description="The server's API key (PLOT_API_KEY).")


def check_api_key(api_key: str | None, authorization: str | None) -> None:
    """Raise :class:`Unauthorized` unless ``authorization`` (the header's value) is
    ``Bearer <api_key>``; nothing to check without a key. Read as :class:`HTTPBearer` reads it,
    so the route dependency and the request gate (:mod:`service.api.middleware`) agree."""
    if api_key is None:
        return
    scheme, credentials = get_authorization_scheme_param(authorization)
    if scheme.lower() != "bearer" or not credentials:
        raise Unauthorized(
            Problem(
                ("header", "authorization"),
                "missing 'Authorization: Bearer <key>'",
                "missing_api_key",
            )
        )
    if not hmac.compare_digest(credentials.encode(), api_key.encode()):
        raise Unauthorized(Problem(("header", "authorization"), "wrong API key", "invalid_api_key"))


async def require_api_key(
    settings: SettingsDep,
    credentials: Annotated[HTTPAuthorizationCredentials | None, Depends(_bearer)],
) -> None:
    """With an API key configured, demand ``Authorization: Bearer <key>`` (401 otherwise)."""
    check_api_key(
        settings.api_key,
        None if credentials is None else f"{credentials.scheme} {credentials.credentials}",
    )


Authorized = [Depends(require_api_key)]
