"""The FastAPI application of ``biteask serve``: security, templates, and the three sets of routes.

:func:`create_app` wires a :class:`~biteask.web.hub.SessionHub` and an
:class:`~biteask.web.security.Access` into an app. At start (the lifespan)
every session the hub has open is started (the command opens them first, so
bad input is one clear line before the server listens); at shutdown every
robot is stopped and every log closed. ``/`` redirects to the current meal's page.
"""

from __future__ import annotations

from collections.abc import AsyncIterator, Callable
from contextlib import asynccontextmanager
from typing import Any

from fastapi import FastAPI, Request, Response
from fastapi.exceptions import HTTPException, RequestValidationError
from fastapi.responses import JSONResponse, RedirectResponse
from fastapi.staticfiles import StaticFiles
from jinja2 import Environment, PackageLoader, StrictUndefined, select_autoescape
from starlette.middleware.trustedhost import TrustedHostMiddleware

from biteask.web.guard import GuardMiddleware
from biteask.web.hot_paths import HotPaths
from biteask.web.hub import SessionHub
from biteask.web.security import LOOPBACK_HOSTS, Access


def template_environment() -> Environment:
    """The templates' environment: autoescaped, and an unknown variable is an error."""
    return Environment(
        loader=PackageLoader("biteask.web"),
        autoescape=select_autoescape(),
        undefined=StrictUndefined,
    )


def create_app(
    hub: SessionHub,
    access: Access,
    *,
    on_ready: Callable[[SessionHub], None] | None = None,
) -> FastAPI:
    """The server's app: pages, API and events for every session of ``hub``."""

    @asynccontextmanager
    async def lifespan(app: FastAPI) -> AsyncIterator[None]:
        hub.start_all()
        if on_ready is not None:
            on_ready(hub)
        try:
            yield
        finally:
            await hub.close()

    app = FastAPI(title="biteask", lifespan=lifespan, docs_url=None, redoc_url=None)
    app.state.hub = hub
    app.state.access = access
    app.state.templates = template_environment()
    _add_security(app, access)
    from biteask.web import routes_api, routes_person, routes_researcher

    app.include_router(routes_person.router)
    app.include_router(routes_researcher.router)
    app.include_router(routes_api.router)
    app.mount("/static", StaticFiles(packages=[("biteask.web", "static")]), name="static")

    @app.get("/", include_in_schema=False)
    async def root() -> Response:
        # The address a person types or bookmarks leads to the meal (the token, if any,
        # was checked and moved to a cookie before this).
        sid = current_session(hub)
        if sid is None:
            raise HTTPException(404, "no meal is being served; start one with POST /api/sessions")
        return RedirectResponse(f"/s/{sid}", status_code=303)

    @app.get("/favicon.ico", include_in_schema=False)
    async def no_icon() -> Response:
        # Browsers ask for it on every page; "no content" keeps their consoles quiet.
        return Response(status_code=204)

    _add_error_pages(app)
    return app


def current_session(hub: SessionHub) -> str | None:
    """The meal ``/`` leads to: the newest one not ended, else the newest (None: no meal)."""
    unfinished = hub.unfinished()
    if unfinished:
        return unfinished[-1]
    return next(reversed(hub.sessions), None)


def _add_security(app: FastAPI, access: Access) -> None:
    # Innermost of these: STOP, the state and the heartbeats pass the host and token checks.
    app.add_middleware(HotPaths, hub=app.state.hub, access=access)
    if access.token is None:
        # Loopback: the Host header must name this machine (no DNS rebinding).
        hosts = [h for h in LOOPBACK_HOSTS if h != "::1"] + ["[::1]", "testserver"]
        app.add_middleware(TrustedHostMiddleware, allowed_hosts=hosts)
    # Outermost: every answer, the other middleware's refusals too, carries the headers.
    app.add_middleware(GuardMiddleware, access=access)


def _add_error_pages(app: FastAPI) -> None:
    @app.exception_handler(HTTPException)
    async def http_error(request: Request, exc: HTTPException) -> Response:
        return error_response(request, exc.status_code, str(exc.detail))

    @app.exception_handler(RequestValidationError)
    async def bad_request(request: Request, exc: RequestValidationError) -> Response:
        problems = "; ".join(
            f"field `{'.'.join(str(p) for p in e['loc'][1:])}`: {e['msg']}" for e in exc.errors()
        )
        return error_response(request, 422, problems)


def error_response(request: Request, status: int, detail: str) -> Response:
    """An error as JSON (the API, htmx) or as a page (a person's browser)."""
    wants_page = not request.url.path.startswith("/api/") and "hx-request" not in request.headers
    if not wants_page:
        return JSONResponse({"detail": detail}, status_code=status)
    titles = {401: "Not allowed", 403: "Not allowed", 404: "Not found", 409: "Already answered"}
    context: dict[str, Any] = {
        "status": status,
        "title": titles.get(status, "Something is wrong"),
        "detail": detail,
    }
    html = request.app.state.templates.get_template("error.html").render(**context)
    return Response(html, status_code=status, media_type="text/html")
