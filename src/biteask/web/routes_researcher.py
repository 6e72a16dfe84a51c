"""The researcher's view of a session: every decision, live. Never linked from the person's page.

Each row is one rule decision: the module, the rule and its ε, the workload
the rule saw, whether it asked, the models' confidences and the rule's own
quantities (for Rule 2, the prediction set; for Rules 1a/1b, the intervals
and the confidence), newest first, with the number of questions so far.
"""

from __future__ import annotations

from typing import Any

from fastapi import APIRouter, Request
from fastapi.responses import HTMLResponse
from sse_starlette import EventSourceResponse

from biteask.web.hub import LiveSession
from biteask.web.routes_person import live_session, render, screen_stream
from biteask.web.views import researcher_rows

router = APIRouter()


def _context(live: LiveSession) -> dict[str, Any]:
    meta = live.engine.log.meta
    return {
        "sid": live.sid,
        "lang": "en",
        "rows": researcher_rows(live.engine.log),
        "status": live.status,
        "settings": meta.get("settings", {}),
        "sources": meta.get("sources", {}),
        "events_url": f"/s/{live.sid}/researcher/events",
    }


@router.get("/s/{sid}/researcher", response_class=HTMLResponse)
async def researcher(request: Request, sid: str) -> HTMLResponse:
    """The researcher's page: the session's settings and its decisions so far."""
    live = live_session(request, sid)
    return HTMLResponse(render(request, "researcher.html", _context(live)))


@router.get("/s/{sid}/researcher/events")
async def researcher_events(request: Request, sid: str) -> EventSourceResponse:
    """The decisions table, now and whenever the session moves (event ``decisions``)."""
    live = live_session(request, sid)
    return screen_stream(
        request, live, "decisions", lambda: render(request, "researcher_rows.html", _context(live))
    )
