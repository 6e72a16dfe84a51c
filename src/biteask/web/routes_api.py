"""The JSON API: open sessions, read a session's state, answer, STOP, heartbeat (for scripts).

Every POST carries a CSRF token in the ``X-CSRF-Token`` header: the
server's token for ``api`` (``GET /api/csrf``) to open a session, the
session's own (in its state) for the rest. The answer rules are the page's:
409 for a stale question, 422 for a value not offered, 423 for an answer
within the guard window after STOP (the state's ``hold_s`` says how long).
"""

from __future__ import annotations

from typing import Any

from fastapi import APIRouter, BackgroundTasks, HTTPException, Request, Response
from pydantic import BaseModel, ConfigDict, Field

from biteask.errors import BiteaskInputError
from biteask.web.hub import LiveSession
from biteask.web.routes_person import apply_answer, hub_of, live_session
from biteask.web.security import API_SCOPE, CSRF_HEADER, Access
from biteask.web.views import question_view

router = APIRouter(prefix="/api")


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


def _summary(live: LiveSession) -> dict[str, str]:
    return {
        "id": live.sid,
        "status": live.status,
        "url": f"/s/{live.sid}",
        "researcher_url": f"/s/{live.sid}/researcher",
    }


@router.get("/csrf")
async def csrf(request: Request) -> dict[str, str]:
    """The CSRF token for opening sessions (readable only by this origin)."""
    access: Access = request.app.state.access
    return {"csrf": access.csrf(API_SCOPE)}


@router.get("/sessions")
async def sessions(request: Request) -> dict[str, list[dict[str, str]]]:
    """Every session this server runs."""
    return {"sessions": [_summary(live) for live in hub_of(request).sessions.values()]}


@router.post("/sessions", status_code=201)
async def open_new(request: Request, body: NewSession) -> dict[str, str]:
    """Open a session and start it."""
    _check_csrf(request, API_SCOPE)
    chosen = body.model_dump(exclude_none=True)
    dish = chosen.pop("dish", None)
    try:
        sid = hub_of(request).create(chosen, dish=dish)
    except BiteaskInputError as exc:
        raise HTTPException(422, str(exc)) from None
    access: Access = request.app.state.access
    return {**_summary(hub_of(request).get(sid)), "csrf": access.csrf(sid)}


@router.get("/sessions/{sid}")
async def state(request: Request, sid: str) -> dict[str, Any]:
    """What the session's page shows now, as data."""
    live = live_session(request, sid)
    screen = live.front.screen
    access: Access = request.app.state.access
    question = None
    if screen.kind in ("question", "unreachable") and screen.question is not None:
        question = question_view(screen.question, screen.auto_continue_s)
    return {
        **_summary(live),
        "version": screen.version,
        "csrf": access.csrf(sid),
        "question": question,
        "message": screen.message,
        "motion": None
        if screen.motion is None
        else dict(zip(("food", "action"), screen.motion, strict=True)),
        "reason": live.reason,
        # Seconds left of the guard window after STOP: no answer is taken until then.
        "hold_s": round(live.front.held_for(), 3),
    }


@router.post("/sessions/{sid}/answer")
async def answer(request: Request, sid: str, body: AnswerIn) -> dict[str, bool]:
    """Answer the question shown now (409 stale, 422 not offered, 423 within STOP's window)."""
    live = live_session(request, sid)
    _check_csrf(request, sid)
    await apply_answer(live, body.question, body.value, body.modality)
    return {"accepted": True}


@router.post("/sessions/{sid}/stop")
async def stop(request: Request, sid: str, background: BackgroundTasks) -> dict[str, bool]:
    """STOP: cancel every robot goal of the session (the press is logged after the answer)."""
    live_session(request, sid)
    _check_csrf(request, sid)
    press = await hub_of(request).stop(sid)
    background.add_task(hub_of(request).log_stop, sid, press)
    return {"stopped": True}


@router.post("/sessions/{sid}/heartbeat")
async def heartbeat(request: Request, sid: str) -> Response:
    """The client is alive (the robot moves only while one is)."""
    live = live_session(request, sid)
    _check_csrf(request, sid)
    live.robot.beat()
    return Response(status_code=204)
