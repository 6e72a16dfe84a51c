"""STOP, the state and the heartbeats answered before FastAPI's routing, by its rules.

The hot paths (``biteask.web.hot_paths``) answer the requests that come most
and the one that must not wait; everything they do not answer goes on to the
routes. Checked on an app in this process (its meals opened, not started):
the state is encoded once per change of the screen, with an ETag a poll may
send back (304); a STOP's cancel is out before its answer starts and its
press is logged after it; a page's STOP form is read here and, when its token
is wrong, given whole to the route, which refuses it as before.
"""

from __future__ import annotations

import asyncio
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest

pytest.importorskip("fastapi")

import httpx

from biteask.web.app import create_app
from biteask.web.hot_paths import read_body, replay
from biteask.web.hub import HubSettings, LiveSession, SessionHub
from biteask.web.security import Access


@pytest.fixture
def served(tmp_path: Path) -> Iterator[tuple[SessionHub, Access, LiveSession]]:
    hub = SessionHub(tmp_path, HubSettings())
    access = Access.for_folder(tmp_path, "127.0.0.1")
    live = hub.get(hub.open_new())  # opened, not started: its screen stays "working"
    yield hub, access, live
    hub._close(live)


def _client(hub: SessionHub, access: Access) -> httpx.AsyncClient:
    transport = httpx.ASGITransport(app=create_app(hub, access))
    return httpx.AsyncClient(transport=transport, base_url="http://127.0.0.1")


def test_the_state_is_encoded_once_per_change_of_the_screen(
    served: tuple[SessionHub, Access, LiveSession],
) -> None:
    hub, access, live = served

    async def scenario() -> list[httpx.Response]:
        async with _client(hub, access) as api:
            url = f"/api/sessions/{live.sid}"
            first, second = await api.get(url), await api.get(url)
            unchanged = await api.get(url, headers={"If-None-Match": first.headers["etag"]})
            live.front.working()  # a change of screen: version 2
            changed = await api.get(url, headers={"If-None-Match": first.headers["etag"]})
            return [first, second, unchanged, changed]

    first, second, unchanged, changed = asyncio.run(scenario())
    assert first.status_code == second.status_code == 200
    assert first.content == second.content
    assert first.json() == {
        "id": live.sid,
        "status": "working",
        "url": f"/s/{live.sid}",
        "researcher_url": f"/s/{live.sid}/researcher",
        "version": 1,
        "csrf": access.csrf(live.sid),
        "question": None,
        "message": None,
        "motion": None,
        "reason": None,
        "hold_s": 0.0,
    }
    assert (unchanged.status_code, unchanged.content) == (304, b"")
    assert changed.status_code == 200 and changed.json()["version"] == 2
    assert changed.headers["etag"] != first.headers["etag"]
    # Two versions seen, two encodings: the reads in between were the kept bytes.
    assert live.state_json.encodings == 2
    # The security headers are set on the hot paths' answers too.
    assert first.headers["cache-control"] == "no-store"
    assert first.headers["x-content-type-options"] == "nosniff"


def test_within_the_guard_window_the_state_counts_down_afresh(
    served: tuple[SessionHub, Access, LiveSession],
) -> None:
    hub, access, live = served

    async def scenario() -> list[httpx.Response]:
        async with _client(hub, access) as api:
            headers = {"X-CSRF-Token": access.csrf(live.sid)}
            assert (await api.post(f"/api/sessions/{live.sid}/stop", headers=headers)).json() == {
                "stopped": True
            }
            first = await api.get(f"/api/sessions/{live.sid}")
            await asyncio.sleep(0.05)
            return [first, await api.get(f"/api/sessions/{live.sid}")]

    first, later = asyncio.run(scenario())
    assert 0 < later.json()["hold_s"] < first.json()["hold_s"] <= live.person.stop_guard_s
    assert "etag" not in first.headers  # it changes with every read


def test_a_stops_cancel_is_out_before_its_answer_and_logged_after(
    served: tuple[SessionHub, Access, LiveSession],
) -> None:
    hub, access, live = served
    app = create_app(hub, access)
    seen: list[tuple[str, int, int]] = []

    async def send(message: dict[str, Any]) -> None:
        logged = len(live.engine.log.events("stop_pressed"))
        seen.append((message["type"], live.robot.stops, logged))

    async def receive() -> dict[str, Any]:
        return {"type": "http.request", "body": b"", "more_body": False}

    scope = {
        "type": "http",
        "asgi": {"version": "3.0"},
        "http_version": "1.1",
        "method": "POST",
        "scheme": "http",
        "path": f"/api/sessions/{live.sid}/stop",
        "raw_path": f"/api/sessions/{live.sid}/stop".encode(),
        "query_string": b"",
        "root_path": "",
        "headers": [(b"host", b"127.0.0.1"), (b"x-csrf-token", access.csrf(live.sid).encode())],
        "client": ("127.0.0.1", 50000),
        "server": ("127.0.0.1", 8000),
    }
    asyncio.run(app(scope, receive, send))  # type: ignore[arg-type]
    assert seen == [("http.response.start", 1, 0), ("http.response.body", 1, 0)]
    press = live.engine.log.events("stop_pressed")
    assert len(press) == 1 and press[0].data["screen"] == "working"
    assert "cancel_ms" in press[0].data


def test_a_pages_stop_form_is_answered_here_and_a_wrong_token_refused_by_the_route(
    served: tuple[SessionHub, Access, LiveSession],
) -> None:
    hub, access, live = served

    async def scenario() -> list[httpx.Response]:
        async with _client(hub, access) as api:
            url = f"/s/{live.sid}/stop"
            form = {"csrf": access.csrf(live.sid)}
            htmx = await api.post(url, data=form, headers={"HX-Request": "true"})
            plain = await api.post(url, data=form)
            wrong = await api.post(url, data={"csrf": "0" * 32})
            unknown = await api.post("/s/meal-9/stop", data=form)
            return [htmx, plain, wrong, unknown]

    htmx, plain, wrong, unknown = asyncio.run(scenario())
    assert htmx.status_code == 204
    assert (plain.status_code, plain.headers["location"]) == (303, f"/s/{live.sid}")
    assert wrong.status_code == 403 and "CSRF" in wrong.text
    assert unknown.status_code == 404
    # Two presses taken (the refused one never reached the robot), two logged.
    assert live.robot.stops == 2
    assert len(live.engine.log.events("stop_pressed")) == 2


def test_a_body_read_here_is_given_whole_to_the_route() -> None:
    chunks = [
        {"type": "http.request", "body": b"csrf=ab", "more_body": True},
        {"type": "http.request", "body": b"cd&x=1", "more_body": True},
        {"type": "http.request", "body": b"&y=2", "more_body": False},
    ]

    async def scenario() -> tuple[bytes, bool, bytes]:
        source = iter(chunks)

        async def receive() -> Any:
            return next(source)

        body, whole = await read_body(receive, limit=8)  # more than 8 bytes: not read to its end
        again = replay(body, whole, receive)
        given = b""
        while True:
            message = await again()
            given += message["body"]
            if not message["more_body"]:
                return body, whole, given

    body, whole, given = asyncio.run(scenario())
    assert (body, whole) == (b"csrf=abcd&x=1", False)
    assert given == b"csrf=abcd&x=1&y=2"
