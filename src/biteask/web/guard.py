"""Every answer's security headers, and the server's token: one plain ASGI middleware.

A plain ASGI middleware, not Starlette's ``BaseHTTPMiddleware``
(``@app.middleware("http")``): that one runs each request's app in a task of
its own and passes the answer back through a memory stream, several more
turns of the event loop per request. With 20 meals on one loop a STOP waited
behind every one of those turns of every other request; here a request that
passes goes straight on, and its answer's headers are set as it starts.

With a token (a server off loopback), a GET that carries it in the URL is
sent on without it (303, the token moved to a cookie); any other request
without the token, in its cookie or an ``Authorization: Bearer`` header, is
refused (401).
"""

from __future__ import annotations

from starlette.datastructures import MutableHeaders
from starlette.requests import Request
from starlette.responses import JSONResponse, RedirectResponse, Response
from starlette.types import ASGIApp, Message, Receive, Scope, Send

from biteask.web.security import TOKEN_COOKIE, Access

CONTENT_SECURITY_POLICY = (
    "default-src 'self'; script-src 'self'; style-src 'self' 'unsafe-inline'; "
    "img-src 'self' data:; connect-src 'self'; frame-ancestors 'none'; base-uri 'none'; "
    "form-action 'self'"
)
#: The headers every answer carries (each replaces one the route set).
SECURITY_HEADERS = {
    "Content-Security-Policy": CONTENT_SECURITY_POLICY,
    "X-Content-Type-Options": "nosniff",
    # The page's URL may carry the token: never send it on.
    "Referrer-Policy": "no-referrer",
    "Cache-Control": "no-store",
}


class GuardMiddleware:
    """The token check (off loopback) and :data:`SECURITY_HEADERS` on every HTTP answer."""

    def __init__(self, app: ASGIApp, access: Access) -> None:
        self.app = app
        self.access = access

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        """Refuse or redirect a request without the token; else pass it on, headers added."""
        if scope["type"] != "http":
            await self.app(scope, receive, send)
            return
        if self.access.token is not None:
            refused = self._token_answer(Request(scope))
            if refused is not None:
                await refused(scope, receive, send)
                return

        async def send_with_headers(message: Message) -> None:
            if message["type"] == "http.response.start":
                MutableHeaders(scope=message).update(SECURITY_HEADERS)
            await send(message)

        await self.app(scope, receive, send_with_headers)

    def _token_answer(self, request: Request) -> Response | None:
        """The answer to a request the token decides (None: it may go on)."""
        given = request.query_params.get("token")
        if given is not None and self.access.token_ok(given) and request.method == "GET":
            # The token leaves the URL at once: it lives in a cookie from here on.
            target = request.url.remove_query_params("token")
            response: Response = RedirectResponse(str(target), status_code=303)
            response.set_cookie(TOKEN_COOKIE, given, httponly=True, samesite="strict", path="/")
            return _with_headers(response)
        if not self.access.token_ok(_token(request)):
            answer = JSONResponse({"detail": "a valid session token is required"}, status_code=401)
            return _with_headers(answer)
        return None


def _token(request: Request) -> str | None:
    bearer = request.headers.get("authorization", "")
    if bearer.lower().startswith("bearer "):
        return bearer[7:].strip()
    return request.cookies.get(TOKEN_COOKIE)


def _with_headers(response: Response) -> Response:
    response.headers.update(SECURITY_HEADERS)
    return response
