"""The JSON API: open sessions, read a session's state, answer, STOP, heartbeat (for scripts).

Every POST carries a CSRF token in the ``X-CSRF-Token`` header: the
server's token for ``api`` (``GET /api/csrf``) to open a session, the
session's own (in its state) for the rest. The answer rules are the page's:
409 for a stale question, 422 for a value not offered, 423 for an answer
within the guard window after STOP (the state's ``hold_s`` says how long).
"""

from __future__ import annotations

from fastapi import APIRouter, BackgroundTasks, HTTPException, Request, Response
from pydantic import BaseModel, ConfigDict, Field

from biteask.errors import BiteaskInputError
from biteask.web.hot_paths import STOPPED
from biteask.web.routes_person import apply_answer, hub_of, live_session
from biteask.web.security import API_SCOPE, CSRF_HEADER, Access

router = APIRouter(prefix="/api")
#: The body of an accepted answer, which never changes (JSON).
ACCEPTED = b'{"accepted":true}'


class NewSession(BaseModel):
    """What a script may choose when it opens a session (the rest is the server's)."""

    model_config = ConfigDict(extra="forbid")

    dish: str | None = None
    seed: int | None = Field(default=None, ge=0)
    rule_m1: str | None = None
    rule_m2: str | None = None
    epsilon_m1: float | None = None
    epsilon_m2: float | None = None
    outcome: str | None = None


class AnswerIn(BaseModel):
    """An answer to the question shown now."""

    model_config = ConfigDict(extra="forbid")

    question: str = Field(min_length=1)
    value: str = Field(min_length=1)
    modality: str = "api"


def _check_csrf(request: Request, scope: str) -> None:
    access: Access = request.app.state.access
    if not access.csrf_ok(scope, request.headers.get(CSRF_HEADER)):
        raise HTTPException(403, f"the {CSRF_HEADER} header is missing or wrong")


@router.get("/csrf")
async def csrf(request: Request) -> dict[str, str]:
    """The CSRF token for opening sessions (readable only by this origin)."""
    access: Access = request.app.state.access
    return {"csrf": access.csrf(API_SCOPE)}


@router.get("/sessions")
async def sessions(request: Request) -> dict[str, list[dict[str, str]]]:
    """Every session this server runs."""
    return {"sessions": [live.summary() for live in hub_of(request).sessions.values()]}


@router.post("/sessions", status_code=201)
async def open_new(request: Request, body: NewSession) -> dict[str, str]:
    """Open a session and start it."""
    _check_csrf(request, API_SCOPE)
    chosen = body.model_dump(exclude_none=True)
    dish = chosen.pop("dish", None)
    try:
        sid = await hub_of(request).create(chosen, dish=dish)
    except BiteaskInputError as exc:
        raise HTTPException(422, str(exc)) from None
    access: Access = request.app.state.access
    return {**hub_of(request).get(sid).summary(), "csrf": access.csrf(sid)}


@router.get("/sessions/{sid}")
async def state(request: Request, sid: str) -> Response:
    """What the session's page shows now, as data (encoded once per change: ETag, 304)."""
    live = live_session(request, sid)
    access: Access = request.app.state.access
    return live.state_json.answer(
        live.front,
        live.summary(),
        access.csrf(sid),
        live.reason,
        request.headers.get("if-none-match"),
    )


@router.post("/sessions/{sid}/answer")
async def answer(request: Request, sid: str, body: AnswerIn) -> Response:
    """Answer the question shown now (409 stale, 422 not offered, 423 within STOP's window)."""
    live = live_session(request, sid)
    _check_csrf(request, sid)
    await apply_answer(live, body.question, body.value, body.modality)
    return Response(ACCEPTED, media_type="application/json")


@router.post("/sessions/{sid}/stop")
async def stop(request: Request, sid: str, background: BackgroundTasks) -> Response:
    """STOP: cancel every robot goal of the session (the press is logged after the answer)."""
    live_session(request, sid)
    _check_csrf(request, sid)
    press = await hub_of(request).stop(sid)
    background.add_task(hub_of(request).log_stop, sid, press)
    # A Response as it is: no validation or encoding of a reply that never changes. FastAPI
    # runs ``background`` after it is sent all the same.
    return Response(STOPPED, media_type="application/json")


@router.post("/sessions/{sid}/heartbeat")
async def heartbeat(request: Request, sid: str) -> Response:
    """The client is alive (the robot moves only while one is)."""
    live = live_session(request, sid)
    _check_csrf(request, sid)
    live.robot.beat()
    return Response(status_code=204)
