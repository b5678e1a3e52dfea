"""The dashboard's authentication: a signed session cookie for browsers, or the API key.

With an API key configured, a browser logs in once with the key (``POST /dashboard/login``, a
form) and gets a session cookie; the page and its JSON endpoints accept that cookie or the
usual ``Authorization: Bearer <key>``. The cookie never holds the key: it is

    <session id>.<expiry, unix seconds>.<HMAC-SHA256 of "plot-dashboard:<id>.<expiry>" keyed with
    the API key, hex>

so the server keeps no session table (any server with the key verifies it), a changed key ends
every session, and a forged or edited cookie fails the constant-time signature check. It is
HttpOnly (no script reads it), SameSite=Strict (no other site's page sends it) and, over HTTPS,
Secure. Logging out deletes it and revokes its id in this process until it would have expired.
Without an API key everything is open, like the API.
"""

from __future__ import annotations

import hashlib
import hmac
import secrets
import time
from typing import Annotated

from fastapi import Depends, Request, Response
from fastapi.security import HTTPAuthorizationCredentials, HTTPBearer

from service.api.deps import SettingsDep
from service.core.errors import Problem, Unauthorized

COOKIE = "plot_dashboard_session"
SESSION_SECONDS = 12 * 3600

# The same scheme as the API's (service.api.deps): one "Authorize" button on /docs.
_bearer = HTTPBearer(auto_error=False, description="The server's API key (PLOT_API_KEY).")


def _signature(key: str, payload: str) -> str:
    return hmac.new(key.encode(), f"plot-dashboard:{payload}".encode(), hashlib.sha256).hexdigest()


def new_session(key: str, now: float | None = None) -> tuple[str, int]:
    """A fresh signed session cookie value, and its lifetime in seconds.

    Examples
    --------
    >>> value, seconds = new_session("k", now=0)
    >>> session_id(value, "k", now=1) is not None, session_id(value, "other", now=1)
    (True, None)
    >>> session_id(value, "k", now=seconds + 1) is None  # expired
    True
    """
    expires = int(now if now is not None else time.time()) + SESSION_SECONDS
    payload = f"{secrets.token_hex(16)}.{expires}"
    return f"{payload}.{_signature(key, payload)}", SESSION_SECONDS


def session_id(value: str | None, key: str, now: float | None = None) -> str | None:
    """The session id of a well-signed, unexpired cookie value; None for anything else."""
    if not value or value.count(".") != 2:
        return None
    sid, expires, signature = value.split(".")
    if not hmac.compare_digest(signature.encode(), _signature(key, f"{sid}.{expires}").encode()):
        return None
    if not expires.isdigit() or int(expires) < (now if now is not None else time.time()):
        return None
    return sid


def _revoked(request: Request) -> dict[str, float]:
    """Session ids logged out in this process, with when their cookie expires."""
    revoked: dict[str, float] | None = getattr(request.app.state, "dashboard_revoked", None)
    if revoked is None:
        revoked = request.app.state.dashboard_revoked = {}
    return revoked


def has_session(request: Request, key: str) -> bool:
    """Whether the request carries a valid, not logged-out session cookie."""
    value = request.cookies.get(COOKIE)
    sid = session_id(value, key)
    return sid is not None and sid not in _revoked(request)


def signed_in(request: Request, settings: SettingsDep) -> bool:
    """True without an API key, or with a valid session cookie."""
    return settings.api_key is None or has_session(request, settings.api_key)


def start_session(response: Response, request: Request, key: str) -> None:
    """Set a new session cookie on ``response``."""
    value, seconds = new_session(key)
    response.set_cookie(
        COOKIE,
        value,
        max_age=seconds,
        path="/",
        httponly=True,
        samesite="strict",
        secure=request.url.scheme == "https",
    )


def end_session(response: Response, request: Request, key: str | None) -> None:
    """Delete the session cookie on ``response`` and revoke its id in this process."""
    if key is not None:
        value = request.cookies.get(COOKIE)
        sid = session_id(value, key)
        if sid is not None and value is not None:
            revoked = _revoked(request)
            now = time.time()
            for old in [s for s, expires in revoked.items() if expires < now]:
                del revoked[old]  # expired cookies fail on their own: forget them
            revoked[sid] = float(value.split(".")[1])
    response.delete_cookie(COOKIE, path="/", httponly=True, samesite="strict")


def key_matches(given: str, key: str) -> bool:
    """Constant-time comparison of a submitted key with the server's."""
    return hmac.compare_digest(given.encode(), key.encode())


def require_viewer(
    request: Request,
    settings: SettingsDep,
    credentials: Annotated[HTTPAuthorizationCredentials | None, Depends(_bearer)],
) -> None:
    """The dashboard's JSON endpoints: with an API key configured, demand the session cookie
    or ``Authorization: Bearer <key>`` (401 in the API's error shape otherwise)."""
    key = settings.api_key
    if key is None:
        return
    if credentials is not None:
        if key_matches(credentials.credentials, key):
            return
        raise Unauthorized(Problem(("header", "authorization"), "wrong API key", "invalid_api_key"))
    if has_session(request, key):
        return
    raise Unauthorized(
        Problem(
            ("header", "authorization"),
            f"missing 'Authorization: Bearer <key>' or a dashboard session ({COOKIE} cookie, "
            "from POST /dashboard/login)",
            "missing_api_key",
        )
    )


Viewer = [Depends(require_viewer)]
