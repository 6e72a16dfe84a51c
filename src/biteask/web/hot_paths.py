"""STOP, the state and the heartbeats answered before FastAPI's routing: the hot paths.

Every meal of a server shares one event loop, and the requests that come
most (each client's state read, its heartbeats) and the one that must not
wait (STOP) each went through FastAPI's whole stack: its middleware, a
match against every route, the dependency solving, the answer's validation
and encoding. Under 20 meals that stack was a third of the loop's time, and
a STOP waited behind every other request's share of it.

:class:`HotPaths` is a plain ASGI middleware, inside the host and token
checks (so their rules hold here too), that answers these requests itself
in the plain case, with the very functions the routes use:

- ``POST /api/sessions/{sid}/stop`` and ``POST /s/{sid}/stop``: the cancel
  goes out (:meth:`~biteask.web.hub.SessionHub.stop`) before anything else
  is done with the request, then the answer, then the press is logged
  (:meth:`~biteask.web.hub.SessionHub.log_stop`), as the routes do;
- ``GET /api/sessions/{sid}``: the state's cached bytes
  (:class:`~biteask.web.state_json.StateCache`);
- ``POST /api/sessions/{sid}/heartbeat`` and ``POST /s/{sid}/heartbeat``
  with the CSRF header: 204.

Anything else (an unknown session, a wrong or missing CSRF token, a form
that is not URL-encoded) goes on to the routes, with its body, which answer
it as before (404, 403, ...): one set of rules, whichever way a request comes.
"""

from __future__ import annotations

import re
from urllib.parse import parse_qsl

from starlette.datastructures import Headers
from starlette.responses import RedirectResponse, Response
from starlette.types import ASGIApp, Message, Receive, Scope, Send

from biteask.web.hub import LiveSession, SessionHub
from biteask.web.security import CSRF_HEADER, Access

_SID = r"([a-z0-9][a-z0-9-]{0,39})"  # hub.SESSION_ID
_API = re.compile(rf"/api/sessions/{_SID}(?:/(stop|heartbeat))?")
_PAGE = re.compile(rf"/s/{_SID}/(stop|heartbeat)")
#: The bodies of a STOP's answer (the JSON API's), which never changes.
STOPPED = b'{"stopped":true}'
#: The most of a page's STOP form read here (a bigger one goes on to the route).
MAX_FORM_BYTES = 4096


class HotPaths:
    """The middleware (see the module docstring); ``hub`` and ``access`` are the app's."""

    def __init__(self, app: ASGIApp, hub: SessionHub, access: Access) -> None:
        self.app = app
        self.hub = hub
        self.access = access

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        """Answer a hot request in its plain case; pass every other one on."""
        if scope["type"] == "http":
            path: str = scope["path"]
            if path.startswith("/api/sessions/"):
                if await self._api(scope, receive, send):
                    return
            elif path.startswith("/s/") and scope["method"] == "POST":
                answered, receive = await self._page(scope, receive, send)
                if answered:
                    return
        await self.app(scope, receive, send)

    def _live(self, sid: str, csrf: str | None) -> LiveSession | None:
        """Session ``sid`` when it runs here and ``csrf`` is its token (else None)."""
        live = self.hub.sessions.get(sid)
        if live is None or not self.access.csrf_ok(sid, csrf):
            return None
        return live

    async def _api(self, scope: Scope, receive: Receive, send: Send) -> bool:
        found = _API.fullmatch(scope["path"])
        if found is None:
            return False
        sid, what = found.groups()
        headers = Headers(scope=scope)
        method = scope["method"]
        if what is None and method == "GET":
            live = self.hub.sessions.get(sid)
            if live is None:
                return False
            answer = live.state_json.answer(
                live.front,
                live.summary(),
                self.access.csrf(sid),
                live.reason,
                headers.get("if-none-match"),
            )
            await answer(scope, receive, send)
            return True
        if what is None or method != "POST":
            return False
        live = self._live(sid, headers.get(CSRF_HEADER))
        if live is None:
            return False
        if what == "stop":
            await self._stop(live, Response(STOPPED, media_type="application/json"), scope, send)
        else:
            live.robot.beat()
            await Response(status_code=204)(scope, receive, send)
        return True

    async def _page(self, scope: Scope, receive: Receive, send: Send) -> tuple[bool, Receive]:
        """Whether a page's STOP or heartbeat was answered here; the receive to go on with
        (the body read here is given again to the route)."""
        found = _PAGE.fullmatch(scope["path"])
        if found is None or found.group(1) not in self.hub.sessions:
            return False, receive
        sid, what = found.groups()
        headers = Headers(scope=scope)
        given = headers.get(CSRF_HEADER)
        if what == "stop" and given is None:
            # The page's STOP form carries its token as a field: read it (small, URL-encoded).
            kind = headers.get("content-type", "").split(";")[0].strip()
            if kind != "application/x-www-form-urlencoded":
                return False, receive
            body, whole = await read_body(receive, MAX_FORM_BYTES)
            receive = replay(body, whole, receive)
            if not whole:
                return False, receive
            given = dict(parse_qsl(body.decode("latin-1"))).get("csrf")
        live = self._live(sid, given)
        if live is None:
            return False, receive
        if what == "heartbeat":
            live.robot.beat()
            await Response(status_code=204)(scope, receive, send)
        elif "hx-request" in headers:
            await self._stop(live, Response(status_code=204), scope, send)
        else:
            await self._stop(live, RedirectResponse(f"/s/{sid}", status_code=303), scope, send)
        return True, receive

    async def _stop(self, live: LiveSession, answer: Response, scope: Scope, send: Send) -> None:
        # The cancel first, nothing before it; then the answer; then the press is logged.
        press = await self.hub.stop(live.sid)
        await answer(scope, _no_body, send)
        await self.hub.log_stop(live.sid, press)


async def _no_body() -> Message:
    return {"type": "http.disconnect"}


async def read_body(receive: Receive, limit: int) -> tuple[bytes, bool]:
    """The request's body up to ``limit`` bytes; and whether that is all of it."""
    body = b""
    while True:
        message = await receive()
        if message["type"] != "http.request":
            return body, False
        body += message.get("body", b"")
        if not message.get("more_body", False):
            return body, True
        if len(body) > limit:
            return body, False


def replay(body: bytes, whole: bool, receive: Receive) -> Receive:
    """A receive that gives ``body`` first (read here already), then the rest of the request."""
    given = False

    async def again() -> Message:
        nonlocal given
        if given:
            return await receive()
        given = True
        return {"type": "http.request", "body": body, "more_body": not whole}

    return again
