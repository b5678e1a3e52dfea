"""The dashboard: a live page at ``/dashboard`` and the JSON its charts are drawn from.

``GET /dashboard`` is server-rendered HTML (Jinja2, ``service/templates``): the list of policies
with their headline figures and, for the selected policy (``?policy=``, default the newest), its
figures and charts. ``service/static/dashboard.js`` (no library, no build step, no CDN) draws the
charts as SVG from ``GET /v1/dashboard/policies/{name}`` and polls it (and ``GET /v1/dashboard``)
to refresh the page. Every series is aggregated in the database (:meth:`Store.batch_series`) into
at most ``points`` buckets, so the page costs the same after 2,000 or 200,000 batches.

Authentication: see :mod:`service.api.routes.dashboard_auth`.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Annotated, Any
from urllib.parse import parse_qs

from fastapi import APIRouter, Query, Request, Response
from fastapi.responses import FileResponse, HTMLResponse, RedirectResponse
from fastapi.templating import Jinja2Templates

from service.api.deps import EngineDep, SettingsDep
from service.api.routes.common import PolicyName, errors
from service.api.routes.dashboard_auth import (
    Viewer,
    end_session,
    key_matches,
    signed_in,
    start_session,
)
from service.core.errors import NotFound, Problem
from service.db.store import Store
from service.domain import PolicyRecord
from service.engine import DecisionEngine
from service.schemas import (
    DashboardBucket,
    DashboardOverview,
    DashboardPolicySummary,
    LastDecideOut,
    PendingAgeOut,
    PolicyDashboard,
    PolicyStatsOut,
)

SERVICE_DIR = Path(__file__).resolve().parents[2]
templates = Jinja2Templates(directory=SERVICE_DIR / "templates")
STATIC_DIR = SERVICE_DIR / "static"
STATIC_FILES = {"dashboard.js": "text/javascript", "dashboard.css": "text/css"}

MAX_POINTS = 500
# Pending loans by age: the band edges, in seconds, and their labels.
AGE_EDGES = (3600.0, 86400.0, 7 * 86400.0, 30 * 86400.0)
AGE_LABELS = ("< 1 h", "1 h - 1 d", "1 - 7 d", "7 - 30 d", ">= 30 d")
REFRESH_SECONDS = 5

# What the page may load: its own script and style, nothing inline, nothing from elsewhere.
_PAGE_HEADERS = {
    "Content-Security-Policy": "default-src 'none'; script-src 'self'; style-src 'self'; "
    "img-src 'self' data:; connect-src 'self'; form-action 'self'; frame-ancestors 'none'; "
    "base-uri 'none'",
    "X-Content-Type-Options": "nosniff",
    "Referrer-Policy": "no-referrer",
    "Cache-Control": "no-store",
}


@dataclass(frozen=True)
class ControlPanel:
    """A panel of the lending controls (rules, budgets, groups, shadow decisions).

    The hook for them: those controls do not exist yet. When one does, append its panel to
    :data:`CONTROL_PANELS`: ``template`` is a file in ``service/templates/controls/`` included in
    each policy's section with the policy's :class:`PolicyDashboard` as ``dash``, and ``key`` the
    name of the field its figures get in :class:`PolicyDashboard` (so the JSON and the page keep
    showing the same numbers, and the test compares them).
    """

    key: str
    title: str
    template: str


CONTROL_PANELS: list[ControlPanel] = []

api = APIRouter(
    prefix="/v1/dashboard", tags=["dashboard"], dependencies=Viewer, responses=errors(401)
)
pages = APIRouter(prefix="/dashboard", include_in_schema=False)


# -- the JSON ------------------------------------------------------------------------------------
def _summary(engine: DecisionEngine, store: Store, record: PolicyRecord) -> dict[str, Any]:
    stats = engine.stats(record.id)
    last = store.last_decide(record.id)
    return {
        "name": record.name,
        "algorithm": record.algorithm,
        "created_at": record.created_at,
        "stats": PolicyStatsOut(**vars(stats), reward=stats.reward),
        "accept_rate": stats.accepted / stats.decisions if stats.decisions else None,
        "last_decide": None if last is None else LastDecideOut(**vars(last)),
    }


def overview(engine: DecisionEngine) -> DashboardOverview:
    store = engine.store
    return DashboardOverview(
        policies=[
            DashboardPolicySummary(**_summary(engine, store, r)) for r in engine.list_policies()
        ]
    )


def policy_dashboard(engine: DecisionEngine, name: str, points: int) -> PolicyDashboard:
    store = engine.store
    record = engine.record(name)
    series = store.batch_series(record.id, points)
    buckets: list[DashboardBucket] = []
    cumulative = 0
    for b in series.buckets:
        reward = b.repaid - b.defaulted
        cumulative += reward
        buckets.append(
            DashboardBucket(
                first_batch=b.first,
                last_batch=b.last,
                last_at=b.last_at,
                decisions=b.decisions,
                accepted=b.accepted,
                exploratory=b.exploratory,
                accept_rate=b.accepted / b.decisions,
                pseudo_labelled=b.pseudo_labelled,
                pseudo_accepted=b.pseudo_accepted,
                outcomes=b.resolved,
                pending=b.pending,
                expired=b.expired,
                repaid=b.repaid,
                defaulted=b.defaulted,
                reward=reward,
                cumulative_reward=cumulative,
                model_version=b.model_version,
            )
        )
    ages = store.pending_by_age(record.id, AGE_EDGES)
    lows = (0.0, *AGE_EDGES)
    highs: tuple[float | None, ...] = (*AGE_EDGES, None)
    return PolicyDashboard(
        **_summary(engine, store, record),
        batches=series.batches,
        points=points,
        series=buckets,
        pending_by_age=[
            PendingAgeOut(label=label, min_age_seconds=low, max_age_seconds=high, count=count)
            for label, low, high, count in zip(AGE_LABELS, lows, highs, ages, strict=True)
        ],
    )


Points = Annotated[
    int,
    Query(ge=1, le=MAX_POINTS, description="The most buckets per series (batches are summed)."),
]


@api.get("", response_model=DashboardOverview)
def get_overview(engine: EngineDep) -> DashboardOverview:
    """Every policy's headline figures: its stats, accept rate and last decide."""
    return overview(engine)


@api.get("/policies/{name}", response_model=PolicyDashboard, responses=errors(404, 422))
def get_policy_dashboard(
    name: PolicyName, engine: EngineDep, points: Points = MAX_POINTS
) -> PolicyDashboard:
    """One policy's figures and chart series, over its decide batches in at most ``points``
    buckets: decisions, accepts and exploratory accepts, PLOT's pseudo-labels, outcomes received
    / pending / expired, the reward (+1 per repaid loan, -1 per default, among the outcomes
    received, counted in the batch of the decision) and its running sum, the model version;
    pending loans by age; the last decide's latency."""
    return policy_dashboard(engine, name, points)


# -- the page ------------------------------------------------------------------------------------
def _page(request: Request, name: str, context: dict[str, Any], status_code: int = 200) -> Response:
    return templates.TemplateResponse(
        request, name, context, status_code=status_code, headers=_PAGE_HEADERS
    )


@pages.get("", response_class=HTMLResponse)
def dashboard(
    request: Request,
    engine: EngineDep,
    settings: SettingsDep,
    policy: Annotated[str | None, Query(max_length=64)] = None,
) -> Response:
    """The page: the policy list, and the selected policy's figures and charts."""
    if not signed_in(request, settings):
        return RedirectResponse("/dashboard/login", status_code=303)
    board = overview(engine)
    names = [p.name for p in board.policies]
    if policy is not None and policy not in names:
        raise NotFound(Problem(("query", "policy"), f"no policy named {policy!r}", "not_found"))
    newest = max(board.policies, key=lambda p: p.created_at).name if names else None
    selected = policy or newest
    dash = policy_dashboard(engine, selected, MAX_POINTS) if selected else None
    return _page(
        request,
        "dashboard.html",
        {
            "overview": board,
            "dash": dash,
            "dash_json": dash.model_dump(mode="json") if dash else None,
            "control_panels": CONTROL_PANELS,
            "refresh_seconds": REFRESH_SECONDS,
            "auth": settings.api_key is not None,
        },
    )


@pages.get("/login", response_class=HTMLResponse)
def login_form(request: Request, settings: SettingsDep) -> Response:
    """The login form (with an API key configured; otherwise straight to the page)."""
    if signed_in(request, settings):
        return RedirectResponse("/dashboard", status_code=303)
    return _page(request, "login.html", {"error": None})


@pages.post("/login", response_class=HTMLResponse)
async def login(request: Request, settings: SettingsDep) -> Response:
    """Check the submitted key (form field ``key``); right: a session cookie and the page."""
    key = settings.api_key
    if key is None:
        return RedirectResponse("/dashboard", status_code=303)
    # A form body, parsed here: python-multipart (FastAPI's Form) is not worth a dependency.
    fields = parse_qs((await request.body()).decode("utf-8", "replace"), max_num_fields=10)
    given = (fields.get("key") or [""])[0]
    if not key_matches(given, key):
        return _page(request, "login.html", {"error": "Wrong API key."}, status_code=401)
    response = RedirectResponse("/dashboard", status_code=303)
    start_session(response, request, key)
    return response


@pages.post("/logout")
def logout(request: Request, settings: SettingsDep) -> Response:
    """Delete the session cookie (and revoke it); back to the login form."""
    response = RedirectResponse(
        "/dashboard/login" if settings.api_key else "/dashboard", status_code=303
    )
    end_session(response, request, settings.api_key)
    return response


@pages.get("/static/{filename}")
def static(filename: str) -> Response:
    """The page's script and style sheet (no data in them: open to all)."""
    media_type = STATIC_FILES.get(filename)
    if media_type is None:
        raise NotFound(Problem(("path", "filename"), "no such file", "not_found"))
    return FileResponse(
        STATIC_DIR / filename,
        media_type=media_type,
        headers={"Cache-Control": "no-cache", "X-Content-Type-Options": "nosniff"},
    )
