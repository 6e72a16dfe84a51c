"""The JSON API's state of a session (``GET /api/sessions/{sid}``), encoded once per change.

Every client polls it (the load test's every 20 ms while no question is
shown), and the state changes only when the screen does: so each session
keeps its last answer's bytes, keyed by what they are made of (the screen's
version, the meal's end reason), and serves them again until one changes.
No pydantic validation or ``jsonable_encoder`` walk per read: the data is
plain JSON already (strings, numbers, lists of them).

Within the guard window after STOP the state's ``hold_s`` counts down, so
those reads are encoded afresh (and carry no ETag). Otherwise each answer
carries an ``ETag``; a read whose ``If-None-Match`` names it is answered 304
with no body (a script that polls may send it back).
"""

from __future__ import annotations

import json
import zlib
from dataclasses import dataclass
from typing import Any

from starlette.responses import Response

from biteask.web.front import WebFrontEnd
from biteask.web.views import question_view


@dataclass(frozen=True)
class _Encoded:
    version: int
    reason: str | None
    body: bytes
    etag: str


def state_data(
    front: WebFrontEnd, summary: dict[str, str], csrf: str, reason: str | None, hold_s: float
) -> dict[str, Any]:
    """The state as data: the session's summary, its screen, and ``hold_s``."""
    screen = front.screen
    question = None
    if screen.kind in ("question", "unreachable") and screen.question is not None:
        question = question_view(screen.question, screen.auto_continue_s)
    return {
        **summary,
        "version": screen.version,
        "csrf": csrf,
        "question": question,
        "message": screen.message,
        "motion": None
        if screen.motion is None
        else dict(zip(("food", "action"), screen.motion, strict=True)),
        "reason": reason,
        # Seconds left of the guard window after STOP: no answer is taken until then.
        "hold_s": hold_s,
    }


def encode(data: dict[str, Any]) -> bytes:
    """``data`` as the JSON Starlette's ``JSONResponse`` writes (UTF-8, compact)."""
    return json.dumps(
        data, ensure_ascii=False, allow_nan=False, indent=None, separators=(",", ":")
    ).encode("utf-8")


class StateCache:
    """One session's last encoded state, and the answer to a read of it."""

    def __init__(self) -> None:
        self._last: _Encoded | None = None
        #: How many times the state was encoded (a test counts them).
        self.encodings = 0

    def answer(
        self,
        front: WebFrontEnd,
        summary: dict[str, str],
        csrf: str,
        reason: str | None,
        if_none_match: str | None,
    ) -> Response:
        """The state's answer: the bytes kept while nothing changed, 304 when asked so."""
        held = round(front.held_for(), 3)
        if held > 0:
            self.encodings += 1
            body = encode(state_data(front, summary, csrf, reason, held))
            return Response(body, media_type="application/json")
        version = front.screen.version
        last = self._last
        if last is None or last.version != version or last.reason != reason:
            self.encodings += 1
            body = encode(state_data(front, summary, csrf, reason, 0.0))
            etag = f'"{version}-{zlib.crc32(body):08x}"'
            last = self._last = _Encoded(version, reason, body, etag)
        if if_none_match is not None and last.etag in if_none_match:
            return Response(status_code=304, headers={"ETag": last.etag})
        return Response(last.body, media_type="application/json", headers={"ETag": last.etag})
