"""STOP answers while another meal's log commit is slow: no commit is made on the event loop.

Two meals on one hub, its app served on an event loop of its own thread, as
``biteask serve`` serves every meal on one loop. Meal 2's commits are made
slow (its SQLite connections sleep in ``COMMIT``: a disk that takes
``SLOW_S`` to fsync). A STOP on meal 2 starts its slow commit (the press's
record); meanwhile a STOP on meal 1 is sent from this thread, as a person's
click, and must be answered, its cancel out, well before meal 2's commit
ends. On a loop that made the commit itself, meal 1's STOP would wait it out.
"""

from __future__ import annotations

import asyncio
import sqlite3
import threading
import time
from collections.abc import Callable, Coroutine, Iterator
from concurrent.futures import Future
from pathlib import Path
from typing import Any, TypeVar

import pytest

pytest.importorskip("fastapi")

import httpx

from biteask.live.log import SessionLog
from biteask.web.app import create_app
from biteask.web.hub import HubSettings, SessionHub
from biteask.web.security import Access

T = TypeVar("T")
#: How long each of meal 2's commits takes, seconds.
SLOW_S = 1.5
#: How soon meal 1's STOP must be answered meanwhile: a small share of SLOW_S.
ANSWERED_WITHIN_S = 0.3

ARMED = threading.Event()
ENTERED = threading.Event()


class SlowCommits(sqlite3.Connection):
    """A connection whose COMMIT sleeps ``SLOW_S`` once :data:`ARMED` (a slow disk)."""

    def execute(self, sql: str, parameters: Any = (), /) -> sqlite3.Cursor:
        if sql == "COMMIT" and ARMED.is_set():
            ENTERED.set()
            time.sleep(SLOW_S)
        return super().execute(sql, parameters)


@pytest.fixture
def slow_meal_2(monkeypatch: pytest.MonkeyPatch) -> Iterator[None]:
    """Every SQLite connection to meal 2's log is a :class:`SlowCommits` (once armed)."""
    real = sqlite3.connect

    def connect(database: Any, *args: Any, **kwargs: Any) -> sqlite3.Connection:
        if "meal-2" in str(database):
            kwargs["factory"] = SlowCommits
        connection: sqlite3.Connection = real(database, *args, **kwargs)
        return connection

    monkeypatch.setattr(sqlite3, "connect", connect)
    ARMED.clear()
    ENTERED.clear()
    yield
    ARMED.clear()


class LoopThread:
    """An event loop running in a thread of its own, as the server's."""

    def __init__(self) -> None:
        self.loop = asyncio.new_event_loop()
        self.thread = threading.Thread(target=self.loop.run_forever, daemon=True)
        self.thread.start()

    def run(self, work: Callable[[], Coroutine[Any, Any, T]]) -> Future[T]:
        """Run ``work()`` on the loop; its future, here."""
        return asyncio.run_coroutine_threadsafe(work(), self.loop)

    def stop(self) -> None:
        self.loop.call_soon_threadsafe(self.loop.stop)
        self.thread.join(timeout=10)
        self.loop.close()


def test_a_stop_does_not_wait_for_another_meals_slow_commit(
    tmp_path: Path, slow_meal_2: None
) -> None:
    hub = SessionHub(tmp_path, HubSettings())
    access = Access.for_folder(tmp_path, "127.0.0.1")
    app = create_app(hub, access)  # its lifespan is not run: the meals are opened, not started
    server = LoopThread()

    async def open_two() -> tuple[str, str]:
        # On the loop: a session log belongs to the thread that opened it.
        return hub.open_new(), hub.open_new()

    async def stop(sid: str) -> int:
        transport = httpx.ASGITransport(app=app)
        async with httpx.AsyncClient(transport=transport, base_url="http://127.0.0.1") as api:
            headers = {"X-CSRF-Token": access.csrf(sid)}
            return (await api.post(f"/api/sessions/{sid}/stop", headers=headers)).status_code

    try:
        assert server.run(open_two).result(timeout=30) == ("meal-1", "meal-2")
        ARMED.set()
        slow = server.run(lambda: stop("meal-2"))  # its press's record: a slow commit
        assert ENTERED.wait(timeout=10), "meal 2's commit never began"
        clicked = time.perf_counter()
        assert server.run(lambda: stop("meal-1")).result(timeout=10) == 200
        answered = time.perf_counter() - clicked
        assert slow.result(timeout=10) == 200
    finally:
        ARMED.clear()
        server.run(hub.close).result(timeout=30)
        server.stop()
    assert answered < ANSWERED_WITHIN_S, f"meal 1's STOP took {answered:.3f} s"
    # Both presses are on disk, each in its own meal's log: the slow one was only slow.
    for sid in ("meal-1", "meal-2"):
        with SessionLog.open(tmp_path / f"{sid}.db") as log:
            assert [e.data["screen"] for e in log.events("stop_pressed")] == ["working"]
