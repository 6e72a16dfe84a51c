"""The person's page: the screen, its event stream, answers, STOP, heartbeats and settings.

Every POST carries the session's CSRF token. An answer names the question it
answers; one for any other question than the one shown now is refused (409),
a value the question does not offer too (422), one within the guard window
after STOP too (423, see :mod:`biteask.web.front`), so a late or doubled press
is never applied to the wrong question. With htmx, a POST answers 204 and the
next screen comes by the event stream (a late response can never overwrite a
newer screen); without JavaScript, it redirects to the page.
"""

from __future__ import annotations

import asyncio
from collections.abc import AsyncIterator, Callable
from pathlib import Path
from typing import Any

from fastapi import APIRouter, BackgroundTasks, HTTPException, Request, Response
from fastapi.responses import FileResponse, HTMLResponse, RedirectResponse
from sse_starlette import EventSourceResponse, ServerSentEvent

from biteask.errors import BiteaskInputError
from biteask.web.front import Held, NotOffered, StaleAnswer
from biteask.web.hub import SESSION_ID, LiveSession, SessionHub
from biteask.web.person import PersonSettings
from biteask.web.security import CSRF_HEADER, Access
from biteask.web.views import screen_view

router = APIRouter()
#: Seconds between keep-alive checks of an idle event stream.
STREAM_POLL_S = 15.0


def hub_of(request: Request) -> SessionHub:
    """The server's sessions."""
    hub: SessionHub = request.app.state.hub
    return hub


def live_session(request: Request, sid: str) -> LiveSession:
    """Session ``sid`` of this server, or 404."""
    if SESSION_ID.fullmatch(sid) is None:
        raise HTTPException(404, f"no session {sid!r}")
    try:
        return hub_of(request).get(sid)
    except KeyError:
        raise HTTPException(404, f"no session {sid!r}") from None


async def checked_form(request: Request, scope: str) -> dict[str, str]:
    """The POST's form fields, once its CSRF token (field or header) is right; else 403."""
    form = await request.form()
    fields = {key: value for key, value in form.items() if isinstance(value, str)}
    access: Access = request.app.state.access
    given = request.headers.get(CSRF_HEADER) or fields.get("csrf")
    if not access.csrf_ok(scope, given):
        raise HTTPException(403, "the CSRF token is missing or wrong; reload the page")
    return fields


def urls(sid: str) -> dict[str, str]:
    """The session's URLs the page and its script use."""
    base = f"/s/{sid}"
    return {
        "events_url": f"{base}/events",
        "settings_url": f"{base}/settings",
        "answer_url": f"{base}/answer",
        "stop_url": f"{base}/stop",
        "heartbeat_url": f"{base}/heartbeat",
    }


def screen_context(request: Request, live: LiveSession) -> dict[str, Any]:
    """What ``screen.html`` is rendered with."""
    access: Access = request.app.state.access
    screen = screen_view(live.front.screen, live.engine.log, live.sid)
    return {
        "screen": screen,
        "sid": live.sid,
        "csrf": access.csrf(live.sid),
        # What is left of the guard window after STOP, so a reloaded page holds too.
        "hold_ms": round(live.front.held_for() * 1000),
        **urls(live.sid),
    }


def render(request: Request, template: str, context: dict[str, Any]) -> str:
    """``template`` rendered with ``context``."""
    return str(request.app.state.templates.get_template(template).render(**context))


def _done(request: Request, sid: str) -> Response:
    if "hx-request" in request.headers:
        return Response(status_code=204)
    return RedirectResponse(f"/s/{sid}", status_code=303)


@router.get("/s/{sid}", response_class=HTMLResponse)
async def page(request: Request, sid: str) -> HTMLResponse:
    """The person's page, the current screen in it."""
    live = live_session(request, sid)
    context = screen_context(request, live)
    context.update(person=live.person.model_dump(), lang="en")
    return HTMLResponse(render(request, "page.html", context))


@router.get("/s/{sid}/screen", response_class=HTMLResponse)
async def screen(request: Request, sid: str) -> HTMLResponse:
    """The current screen alone (the fragment the event stream sends)."""
    live = live_session(request, sid)
    return HTMLResponse(render(request, "screen.html", screen_context(request, live)))


@router.get("/s/{sid}/events")
async def events(request: Request, sid: str) -> EventSourceResponse:
    """The screen, now and at every change (server-sent events, event ``screen``)."""
    live = live_session(request, sid)
    return screen_stream(
        request,
        live,
        "screen",
        lambda: render(request, "screen.html", screen_context(request, live)),
    )


def screen_stream(
    request: Request, live: LiveSession, event: str, html: Callable[[], str]
) -> EventSourceResponse:
    """Server-sent events ``event``: ``html()`` now and at every change of the session's screen."""

    async def stream() -> AsyncIterator[ServerSentEvent]:
        shown = -1
        while True:
            version = live.front.screen.version
            if version != shown:
                shown = version
                yield ServerSentEvent(data=html(), event=event, id=str(shown), retry=1000)
            if await request.is_disconnected():
                return
            await live.front.changed(shown, STREAM_POLL_S)

    return EventSourceResponse(stream(), ping=STREAM_POLL_S)


@router.post("/s/{sid}/answer")
async def answer(request: Request, sid: str) -> Response:
    """The person's answer to the question shown now (409 stale, 422 not offered)."""
    live = live_session(request, sid)
    fields = await checked_form(request, sid)
    missing = [name for name in ("question", "value") if not fields.get(name)]
    if missing:
        raise HTTPException(422, f"field `{missing[0]}`: required")
    await apply_answer(
        live, fields["question"], fields["value"], fields.get("modality") or "pointer"
    )
    return _done(request, sid)


#: The answer came within the guard window after STOP and was not taken (423 Locked: the
#: page is held, not wrong; the same press is taken once the window has passed).
HELD_STATUS = 423
#: How long an answer's request waits for the engine to commit it (it takes milliseconds).
COMMIT_WAIT_S = 5.0
#: Seconds between looks at the log while an answer's request waits for its commit.
COMMIT_RECHECK_S = 0.05
#: Longest question id the server reads (ids are short: ``bite-3/t-2/m1/which/page-2``).
MAX_ID_LENGTH = 200


async def apply_answer(live: LiveSession, question: str, value: str, modality: str) -> None:
    """Hand the answer to the engine and wait until it is on disk; or the HTTP error saying why not.

    "Accepted" means committed: the request answers only once the answer's
    event is in the log (the engine writes it as soon as it wakes), so a
    server killed right after a 200 has not lost it.
    """
    if len(question) > MAX_ID_LENGTH or len(value) > MAX_ID_LENGTH:
        raise HTTPException(422, f"field `question` or `value`: longer than {MAX_ID_LENGTH}")
    try:
        live.front.answer(question, value, modality)
    except StaleAnswer as exc:
        raise HTTPException(409, str(exc)) from None
    except NotOffered as exc:
        raise HTTPException(422, str(exc)) from None
    except Held as exc:
        raise HTTPException(HELD_STATUS, str(exc)) from None
    key = f"{question}/answer"
    loop = asyncio.get_running_loop()
    deadline = loop.time() + COMMIT_WAIT_S
    while live.engine.log.find(key) is None:
        left = deadline - loop.time()
        if left <= 0:
            raise HTTPException(503, "the answer was taken but is not on disk yet; reload")
        # Woken by the engine once it has committed (no read of the log every 2 ms, which
        # 20 meals' answers made on the loop); the log is looked at again now and then.
        await live.front.wait_committed(question, min(left, COMMIT_RECHECK_S))


@router.post("/s/{sid}/stop")
async def stop(request: Request, sid: str, background: BackgroundTasks) -> Response:
    """STOP: cancel every robot goal of the session; the press is logged after the answer."""
    live_session(request, sid)
    await checked_form(request, sid)
    press = await hub_of(request).stop(sid)
    background.add_task(hub_of(request).log_stop, sid, press)
    return _done(request, sid)


@router.post("/s/{sid}/heartbeat")
async def heartbeat(request: Request, sid: str) -> Response:
    """The page is alive (the robot moves only while it is)."""
    live = live_session(request, sid)
    await checked_form(request, sid)
    live.robot.beat()
    return Response(status_code=204)


@router.get("/s/{sid}/settings", response_class=HTMLResponse)
async def settings_page(request: Request, sid: str) -> HTMLResponse:
    """The person's settings, to change."""
    live = live_session(request, sid)
    access: Access = request.app.state.access
    context = {
        "sid": sid,
        "csrf": access.csrf(sid),
        "person": live.person.model_dump(),
        "asking": live.asking_levels(),
        "asking_url": f"/s/{sid}/asking",
        "lang": "en",
        "back_url": f"/s/{sid}",
        **urls(sid),
    }
    return HTMLResponse(render(request, "settings.html", context))


@router.post("/s/{sid}/settings")
async def save_settings(request: Request, sid: str) -> Response:
    """New settings for the person (422 names the field out of range)."""
    live = live_session(request, sid)
    fields = await checked_form(request, sid)
    try:
        settings = PersonSettings.from_form(fields)
    except BiteaskInputError as exc:
        raise HTTPException(422, str(exc)) from None
    # How often the robot asks is not on this form: it carries over.
    kept = {"asking": live.person.asking, "operating": live.person.operating}
    await live.set_person(settings.model_copy(update=kept))
    return RedirectResponse(f"/s/{sid}", status_code=303)


@router.post("/s/{sid}/asking")
async def asking(request: Request, sid: str) -> Response:
    """ "Ask me less" or "Ask me more" (field ``direction``): every steered target one step
    down or up; 409 when the meal steers nothing, 422 for another direction."""
    live = live_session(request, sid)
    fields = await checked_form(request, sid)
    if not live.engine.operating:
        raise HTTPException(409, "this meal's asking is fixed: the server runs no --target-sr")
    try:
        await live.ask(fields.get("direction", ""))
    except BiteaskInputError as exc:
        raise HTTPException(422, str(exc)) from None
    # Back to the settings page at its top, where the buttons were (no scrolling anchor).
    return RedirectResponse(f"/s/{sid}/settings", status_code=303)


@router.get("/s/{sid}/image/{bite}")
async def plate_image(request: Request, sid: str, bite: int) -> FileResponse:
    """The photo of bite ``bite``'s plate, when the log names one (never any other file)."""
    live = live_session(request, sid)
    image = live.engine.log.find(f"bite-{bite}/image")
    path = None if image is None else image.data.get("path")
    if not path or not Path(path).is_file():
        raise HTTPException(404, f"bite {bite} has no plate photo")
    return FileResponse(path)
