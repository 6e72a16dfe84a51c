"""A STOP answers while another meal is being opened: the opening is not made on the loop.

As in ``tests/test_web_stop_commits.py``: one hub, its app on an event loop
of its own thread, and every SQLite connection to meal 2's files slow
(``SLOW_S`` in ``COMMIT``, once armed). Meal 1 is open; ``POST
/api/sessions`` opens meal 2, whose log file is built and committed in that
slow ``COMMIT``; meanwhile a STOP on meal 1 must be answered well before
meal 2's opening ends. Were the opening made on the loop (its rules fitted,
its log file made and fsynced, its first events committed: 20–50 ms on a
real disk), meal 1's STOP would wait it out: here, at least ``SLOW_S``.
Then meal 2 is served like any other: its page's state, and a STOP.
"""

from __future__ import annotations

import asyncio
import time
from pathlib import Path

import pytest

pytest.importorskip("fastapi")

import httpx

from biteask.io.locking import FileLock
from biteask.web.app import create_app
from biteask.web.hub import HubSettings, SessionHub
from biteask.web.security import API_SCOPE, Access
from test_web_stop_commits import (
    ANSWERED_WITHIN_S,
    ARMED,
    ENTERED,
    SLOW_S,
    LoopThread,
    slow_meal_2,
)

__all__ = ["slow_meal_2"]  # the fixture, used by name below


def test_a_stop_does_not_wait_for_another_meal_being_opened(
    tmp_path: Path, slow_meal_2: None
) -> None:
    hub = SessionHub(tmp_path, HubSettings())
    access = Access.for_folder(tmp_path, "127.0.0.1")
    app = create_app(hub, access)  # its lifespan is not run: meal 1 is opened, not started
    server = LoopThread()

    async def open_one() -> str:
        return hub.open_new()

    async def post(url: str, scope: str, body: dict[str, int] | None = None) -> httpx.Response:
        transport = httpx.ASGITransport(app=app)
        async with httpx.AsyncClient(transport=transport, base_url="http://127.0.0.1") as api:
            headers = {"X-CSRF-Token": access.csrf(scope)}
            return await api.post(url, headers=headers, json=body)

    async def state(sid: str) -> int:
        transport = httpx.ASGITransport(app=app)
        async with httpx.AsyncClient(transport=transport, base_url="http://127.0.0.1") as api:
            headers = {"X-CSRF-Token": access.csrf(sid)}
            return (await api.get(f"/api/sessions/{sid}", headers=headers)).status_code

    try:
        assert server.run(open_one).result(timeout=30) == "meal-1"
        ARMED.set()
        opening = server.run(lambda: post("/api/sessions", API_SCOPE, {"seed": 3}))
        assert ENTERED.wait(timeout=10), "meal 2's opening never reached its log's commit"
        clicked = time.perf_counter()
        stop = server.run(lambda: post("/api/sessions/meal-1/stop", "meal-1"))
        assert stop.result(timeout=10).status_code == 200
        answered = time.perf_counter() - clicked
        opened = opening.result(timeout=10 + 4 * SLOW_S)
        ARMED.clear()
        assert opened.status_code == 201, opened.text
        assert opened.json()["id"] == "meal-2"
        # Opened on a worker thread, then the loop's: served and stopped like meal 1.
        assert server.run(lambda: state("meal-2")).result(timeout=10) == 200
        stopped = server.run(lambda: post("/api/sessions/meal-2/stop", "meal-2"))
        assert stopped.result(timeout=10).status_code == 200
    finally:
        ARMED.clear()
        server.run(hub.close).result(timeout=30)
        server.stop()
    assert answered < ANSWERED_WITHIN_S, f"meal 1's STOP took {answered:.3f} s"
    assert (tmp_path / "meal-2.db").is_file()


def test_two_meals_opened_at_once_get_their_own_ids_and_a_close_waits_for_both(
    tmp_path: Path,
) -> None:
    # While meal 1 is being opened on its thread its file may not exist yet: the id
    # must be held for it all the same, or the second opening would take it too.
    hub = SessionHub(tmp_path, HubSettings())
    server = LoopThread()

    async def two_then_close() -> tuple[list[str], list[str]]:
        first = asyncio.ensure_future(hub.create({"seed": 1}))
        second = asyncio.ensure_future(hub.create({"seed": 2}))
        ids = list(await asyncio.gather(first, second))
        served = sorted(hub.sessions)
        await hub.close()
        return ids, served

    try:
        ids, served = server.run(two_then_close).result(timeout=60)
    finally:
        server.stop()
    assert ids == ["meal-1", "meal-2"]
    assert served == ["meal-1", "meal-2"]
    assert hub.sessions == {}
    for sid in ids:  # both closed: their locks are free again (a second server may take them)
        FileLock(tmp_path / f"{sid}.db", "a test", "session log", "").acquire().release()
