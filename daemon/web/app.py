"""The dashboard's routes: HTML pages under /, the JSON API under /api/ (OpenAPI described).

Pages: `/` (open alerts, a row a target: its health and the breaks that stand
out, overview.py), a page per target (its health, alerts, breaks and latest
scans), a page per break (width history plot, figures, alert history), a page per scan (depth
map with the breaks), a login form when a token is set, and the alert
acknowledgement form. API: targets, breaks, a break's history (the records of
`crackwatch history --format json`), scans, alerts, acknowledging one.

Writes go through security.Guard; reads are open. Handlers are plain (sync)
functions, so FastAPI runs them in its thread pool while the store's engine
serves each its own connection. Nothing is fetched from the internet: no
Swagger UI, the plots are inline SVG.
"""

from __future__ import annotations

import datetime as dt
import threading
from collections import OrderedDict
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Annotated, Any
from urllib.parse import quote

from fastapi import FastAPI, Form, HTTPException, Query, Request
from fastapi.responses import HTMLResponse, JSONResponse, RedirectResponse, Response
from fastapi.templating import Jinja2Templates
from pydantic import BaseModel, ConfigDict, Field
from starlette.middleware.trustedhost import TrustedHostMiddleware

from crackwatch.daemon.store import Store, acknowledge_alert, open_alerts
from crackwatch.daemon.store.history import HistoryPage, history_page, latest_break_history
from crackwatch.daemon.web import overview, queries
from crackwatch.daemon.web.depthmap import depth_map_svg
from crackwatch.daemon.web.security import COOKIE, Guard, Session
from crackwatch.daemon.web.svg import fmt_time, width_history_svg
from crackwatch.drivers.errors import CrackwatchError
from crackwatch.drivers.ptx import read_ptx_scans

TEMPLATES = Path(__file__).parent / "templates"
LOOPBACK_HOSTS = ("127.0.0.1", "localhost", "::1", "[::1]")
# A break page plots at most this many of its latest measurements (a bounded read).
PAGE_MEASUREMENTS = 2000
# A history API page: this many records unless asked for fewer, never more than the most.
HISTORY_PAGE = 1000
HISTORY_PAGE_MOST = 10_000
# A target page links its latest scans, this many.
TARGET_SCANS = 12


@dataclass(frozen=True)
class AppSettings:
    """What the app serves and how: the store and state directory, the token, the schedule."""

    store: Store
    state_dir: Path
    token: str | None = None
    intervals_s: Mapping[str, float] = field(default_factory=dict)
    # Host names the app answers to (DNS rebinding); None answers any.
    allowed_hosts: tuple[str, ...] | None = LOOPBACK_HOSTS


def _now() -> dt.datetime:
    return dt.datetime.now(dt.UTC)


def _safe_next(target: str | None) -> str:
    """A local path to go back to after a form; anything else goes to /."""
    if not target or not target.startswith("/") or target.startswith("//"):
        return "/"
    return target


def create_app(settings: AppSettings) -> FastAPI:
    """The FastAPI application over `settings.store`."""
    app = FastAPI(
        title="crackwatch",
        description="Crack monitoring: targets, breaks, width histories and alerts.",
        docs_url=None,
        redoc_url=None,
        openapi_url="/api/openapi.json",
    )
    if settings.allowed_hosts is not None:
        app.add_middleware(TrustedHostMiddleware, allowed_hosts=list(settings.allowed_hosts))

    @app.exception_handler(CrackwatchError)
    def crackwatch_error(request: Request, exc: CrackwatchError) -> Response:
        return JSONResponse({"detail": str(exc)}, status_code=400)

    ctx = _Routes(settings)
    for add in (_add_pages, _add_forms, _add_api, _add_api_ack):
        add(app, ctx)
    return app


class HistoryQuery(BaseModel):
    """The query of a page of a break's history."""

    model_config = ConfigDict(frozen=True)

    since: dt.datetime | None = Field(None, description="Records at or after this time")
    until: dt.datetime | None = Field(None, description="Records before this time")
    after: dt.datetime | None = Field(
        None, description="Records after this time (the previous page's last: `X-Next-After`)"
    )
    limit: int = Field(HISTORY_PAGE, ge=1, le=HISTORY_PAGE_MOST, description="Records at most")


class _Routes:
    """What the routes share: the settings, the write guard, the templates, the pictures."""

    def __init__(self, settings: AppSettings) -> None:
        self.settings = settings
        self.store = settings.store
        self.guard = Guard(settings.token)
        self.templates = Jinja2Templates(directory=str(TEMPLATES))
        self.templates.env.globals["fmt_time"] = fmt_time
        self.depth_maps = DepthMaps()

    def session_of(self, request: Request) -> Session | None:
        return self.guard.session(request.cookies.get(COOKIE))

    def page(
        self, request: Request, name: str, context: dict[str, Any], status: int = 200
    ) -> Response:
        guard = self.guard
        session = self.session_of(request)
        cookie = None
        if session is None:
            session, cookie = guard.new_session()
        context = {
            **context,
            "csrf": guard.csrf(session),
            "needs_login": guard.needs_token and not session.authed,
            "needs_token": guard.needs_token,
            "now": _now(),
            "path": request.url.path,
        }
        response = self.templates.TemplateResponse(request, name, context, status_code=status)
        if cookie is not None:
            _set_cookie(response, cookie)
        return response

    def known_target(self, target: str) -> None:
        if target not in queries.target_names(self.store):
            raise HTTPException(404, f"no target {target!r}")


def _add_pages(app: FastAPI, ctx: _Routes) -> None:
    """The HTML pages: the targets, a break, a scan."""

    @app.get("/", response_class=HTMLResponse, include_in_schema=False)
    def index(request: Request) -> Response:
        alerts = queries.alerts(ctx.store, open_only=True)
        rows = overview.target_rows(
            ctx.store, ctx.settings.intervals_s, ctx.settings.state_dir, alerts
        )
        context = {"targets": rows, "alerts": alerts}
        return ctx.page(request, "index.html", context)

    @app.get(
        "/targets/{target:path}/breaks/{label}",
        response_class=HTMLResponse,
        include_in_schema=False,
    )
    def break_page(request: Request, target: str, label: str) -> Response:
        if not queries.break_exists(ctx.store, target, label):
            raise HTTPException(404, f"target {target!r} has no break {label!r}")
        summary = queries.break_summary(ctx.store, target, label)
        if summary is None:
            raise HTTPException(404, f"target {target!r} has no measurement of break {label!r}")
        # The plot and table show the latest measurements; the figures are the whole
        # history's (the store's summary).
        series = latest_break_history(ctx.store, target, label, PAGE_MEASUREMENTS)
        context = {
            "target": target,
            "summary": summary,
            "shown": len(series),
            "plot": width_history_svg(series, rate_mm_per_day=summary.rate.rate_mm_per_day),
            "recent": list(zip(series.datetimes()[-20:], series.width_mm[-20:],
                               series.width_sigma_mm[-20:], series.length_mm[-20:],
                               series.depth_mm[-20:], series.scan_id[-20:], strict=True))[::-1],
            "alerts": queries.alerts(ctx.store, target=target, break_label=label),
        }  # fmt: skip
        return ctx.page(request, "break.html", context)

    # After the break page: a target's path would match its breaks' paths too.
    @app.get("/targets/{target:path}", response_class=HTMLResponse, include_in_schema=False)
    def target_page(request: Request, target: str) -> Response:
        health = [
            h
            for h in queries.target_health(
                ctx.store, ctx.settings.intervals_s, ctx.settings.state_dir
            )
            if h.name == target
        ]
        if not health:
            raise HTTPException(404, f"no target {target!r}")
        context = {
            "h": health[0],
            "breaks": queries.break_summaries(ctx.store, target),
            "scans": queries.recent_scans(ctx.store, target, limit=TARGET_SCANS),
            "alerts": queries.alerts(ctx.store, target=target, open_only=True),
        }
        return ctx.page(request, "target.html", context)

    @app.get("/scans/{scan_id}", response_class=HTMLResponse, include_in_schema=False)
    def scan_page(request: Request, scan_id: int) -> Response:
        scan = queries.scan_by_id(ctx.store, scan_id)
        if scan is None:
            raise HTTPException(404, f"no scan {scan_id}")
        breaks = queries.scan_breaks(ctx.store, scan_id)
        try:
            picture = ctx.depth_maps.get(ctx.settings.state_dir, scan, breaks)
        except CrackwatchError as exc:
            picture = None
            problem = str(exc)
        else:
            problem = None
        context = {"scan": scan, "breaks": breaks, "picture": picture, "problem": problem}
        return ctx.page(request, "scan.html", context)


def _add_forms(app: FastAPI, ctx: _Routes) -> None:
    """The HTML forms: logging in and out, acknowledging an alert."""
    guard = ctx.guard

    @app.get("/login", response_class=HTMLResponse, include_in_schema=False)
    def login_form(request: Request, next: str = "/") -> Response:
        return ctx.page(request, "login.html", {"next": _safe_next(next), "failed": False})

    @app.post("/login", include_in_schema=False)
    def login(
        request: Request,
        token: str = Form(...),
        csrf: str = Form(""),
        next: str = Form("/"),
    ) -> Response:
        if not guard.csrf_ok(ctx.session_of(request), csrf) or not guard.token_matches(token):
            return ctx.page(request, "login.html", {"next": _safe_next(next), "failed": True}, 403)
        _, cookie = guard.new_session(authed=True)
        response = RedirectResponse(_safe_next(next), status_code=303)
        _set_cookie(response, cookie)
        return response

    @app.post("/logout", include_in_schema=False)
    def logout(request: Request, csrf: str = Form("")) -> Response:
        if not guard.csrf_ok(ctx.session_of(request), csrf):
            raise HTTPException(403, "the form is stale: reload the page")
        _, cookie = guard.new_session()
        response = RedirectResponse("/", status_code=303)
        _set_cookie(response, cookie)
        return response

    @app.post("/alerts/{alert_id}/ack", include_in_schema=False)
    def ack_form(
        request: Request, alert_id: int, csrf: str = Form(""), next: str = Form("/")
    ) -> Response:
        if not guard.may_write(ctx.session_of(request), csrf):
            if guard.needs_token:
                return RedirectResponse(f"/login?next={quote(_safe_next(next))}", status_code=303)
            raise HTTPException(403, "the form is stale: reload the page")
        _acknowledge(ctx.store, alert_id)
        return RedirectResponse(_safe_next(next), status_code=303)


def _add_api(app: FastAPI, ctx: _Routes) -> None:
    """The JSON API's reads: targets, breaks, a break's history, scans, open alerts."""

    @app.get("/api/targets", tags=["targets"], summary="Targets and their health")
    def api_targets() -> list[dict[str, Any]]:
        now = _now()
        return [
            h.to_json(now)
            for h in queries.target_health(
                ctx.store, ctx.settings.intervals_s, ctx.settings.state_dir
            )
        ]

    @app.get("/api/targets/{target:path}/breaks", tags=["breaks"], summary="A target's breaks")
    def api_breaks(target: str) -> list[dict[str, Any]]:
        ctx.known_target(target)
        return [b.to_json() for b in queries.break_summaries(ctx.store, target)]

    @app.get(
        "/api/targets/{target:path}/breaks/{label}/history",
        tags=["breaks"],
        summary="A break's measurements, oldest first (the `history --format json` records)",
        description=(
            "One page of records in `since <= time < until`: at most `limit` of them. "
            "When more follow, the response has a `Link: <URL>; rel=\"next\"` header (and "
            "`X-Next-After`, the time of the page's last record): the same query with "
            "`after` set to it gives the next page."
        ),
        responses={200: {"headers": {
            "Link": {"description": 'The next page, `<URL>; rel="next"` (absent on the last)',
                     "schema": {"type": "string"}},
            "X-Next-After": {"description": "The `after` of the next page (absent on the last)",
                             "schema": {"type": "string", "format": "date-time"}},
        }}},
    )  # fmt: skip
    def api_history(
        request: Request,
        response: Response,
        target: str,
        label: str,
        page: Annotated[HistoryQuery, Query()],
    ) -> list[dict[str, Any]]:
        if not queries.break_exists(ctx.store, target, label):
            raise HTTPException(404, f"target {target!r} has no break {label!r}")
        window = HistoryPage(_utc(page.since), _utc(page.until), _utc(page.after), page.limit + 1)
        rows = history_page(ctx.store, target, label, window)
        if len(rows) > page.limit:
            rows = rows[: page.limit]
            last = rows[-1].time.astimezone(dt.UTC).isoformat()
            url = request.url.include_query_params(after=last)
            response.headers["Link"] = f'<{url}>; rel="next"'
            response.headers["X-Next-After"] = last
        return [r.to_json() for r in rows]

    @app.get("/api/targets/{target:path}/scans", tags=["scans"], summary="A target's latest scans")
    def api_scans(target: str, limit: int = 50) -> list[dict[str, Any]]:
        ctx.known_target(target)
        return [
            {
                "id": s.id,
                "target": s.target,
                "time": s.time.isoformat(),
                "status": s.status,
                "points": s.n_points,
                "error": s.error,
            }
            for s in queries.recent_scans(ctx.store, target, limit=max(1, min(limit, 1000)))
        ]

    @app.get("/api/alerts", tags=["alerts"], summary="Open alerts, newest first")
    def api_alerts(target: str | None = None) -> list[dict[str, Any]]:
        return [a.to_json() for a in open_alerts(ctx.store, target=target)]


def _add_api_ack(app: FastAPI, ctx: _Routes) -> None:
    """The JSON API's one write: acknowledging an alert."""
    guard = ctx.guard

    @app.post(
        "/api/alerts/{alert_id}/ack",
        tags=["alerts"],
        summary="Acknowledge an alert",
        description="With a token: `Authorization: Bearer TOKEN` (or `X-Crackwatch-Token`). "
        "Without one (loopback only): any `X-Requested-With` header, or the page's CSRF token "
        "in `X-CSRF-Token`.",
    )
    def api_ack(request: Request, alert_id: int) -> dict[str, Any]:
        bearer = request.headers.get("x-crackwatch-token")
        auth = request.headers.get("authorization", "")
        if auth.lower().startswith("bearer "):
            bearer = auth[7:].strip()
        allowed = guard.may_write(
            ctx.session_of(request),
            request.headers.get("x-csrf-token"),
            bearer=bearer,
            requested_with="x-requested-with" in request.headers,
        )
        if not allowed:
            raise HTTPException(
                401 if guard.needs_token else 403,
                "a token is needed to acknowledge alerts"
                if guard.needs_token
                else "send an X-Requested-With header (cross-site requests are refused)",
            )
        _acknowledge(ctx.store, alert_id)
        view = queries.alert_by_id(ctx.store, alert_id)
        assert view is not None
        return {"id": alert_id, "acknowledged_at": view.acknowledged_at.isoformat()}


def _acknowledge(store: Store, alert_id: int) -> None:
    view = queries.alert_by_id(store, alert_id)
    if view is None:
        raise HTTPException(404, f"no alert {alert_id}")
    if view.acknowledged_at is not None:
        raise HTTPException(409, f"alert {alert_id} is already acknowledged")
    acknowledge_alert(store, alert_id)


def _utc(value: dt.datetime | None) -> dt.datetime | None:
    if value is None:
        return None
    return value.replace(tzinfo=dt.UTC) if value.tzinfo is None else value.astimezone(dt.UTC)


def _set_cookie(response: Response, value: str) -> None:
    response.set_cookie(COOKIE, value, httponly=True, samesite="strict", path="/")


class DepthMaps:
    """The depth map SVGs of the latest scans shown, by scan id and breaks drawn.

    A kept scan never changes, so its picture is drawn once; a reprocessed scan
    (other breaks) is drawn again.
    """

    def __init__(self, size: int = 16) -> None:
        self._size = size
        self._cache: OrderedDict[tuple[Any, ...], str] = OrderedDict()
        self._lock = threading.Lock()

    def get(
        self, state_dir: Path, scan: queries.ScanView, breaks: Sequence[queries.ScanBreak]
    ) -> str:
        key = (scan.id, scan.path, tuple((b.label, b.width_mm) for b in breaks))
        with self._lock:
            if key in self._cache:
                self._cache.move_to_end(key)
                return self._cache[key]
        scans = read_ptx_scans(state_dir / scan.path)
        title = f"depth map of scan {scan.id} of {scan.target}"
        picture = depth_map_svg(scans[0], breaks, title)
        with self._lock:
            self._cache[key] = picture
            while len(self._cache) > self._size:
                self._cache.popitem(last=False)
        return picture
