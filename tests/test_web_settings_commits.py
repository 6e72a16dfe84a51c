"""A STOP answers while another meal's settings or knob commit is slow: none is made on the loop.

As in ``tests/test_web_stop_commits.py``: two meals on one hub, its app on
an event loop of its own thread, meal 2's commits slow (``SLOW_S`` in
``COMMIT``). Meal 2's person saves their settings (``POST /s/meal-2/settings``)
or, with a steered target (``--target-sr``), presses "Ask me more"
(``POST /s/meal-2/asking``: a ``knob_target`` event and the person's
settings); meanwhile a STOP on meal 1 must be answered well before meal 2's
commit ends. Were those commits made on the loop, meal 1's STOP would wait
them out.
"""

from __future__ import annotations

import time
from pathlib import Path

import pytest

pytest.importorskip("fastapi")

import httpx

from biteask.live.log import SessionLog
from biteask.live.session_data import SessionSettings
from biteask.web.app import create_app
from biteask.web.hub import HubSettings, SessionHub
from biteask.web.security import Access
from test_web_stop_commits import (
    ANSWERED_WITHIN_S,
    ARMED,
    ENTERED,
    SLOW_S,
    LoopThread,
    slow_meal_2,
)

__all__ = ["slow_meal_2"]  # the fixture, used by name below
STEERED = SessionSettings(rule_m1="rule_2", targets=(("m1", 0.64),))


@pytest.mark.parametrize(
    ("path", "form", "kinds"),
    [
        ("settings", {"text_size": "150", "stop_guard_s": "2"}, ["person_settings"]),
        ("asking", {"direction": "more"}, ["knob_target", "person_settings"]),
    ],
)
def test_a_stop_does_not_wait_for_another_meals_slow_settings_commit(
    tmp_path: Path, slow_meal_2: None, path: str, form: dict[str, str], kinds: list[str]
) -> None:
    hub = SessionHub(tmp_path, HubSettings(settings=STEERED))
    access = Access.for_folder(tmp_path, "127.0.0.1")
    app = create_app(hub, access)  # its lifespan is not run: the meals are opened, not started
    server = LoopThread()

    async def open_two() -> tuple[str, str]:
        return hub.open_new(), hub.open_new()

    async def post(url: str, sid: str, data: dict[str, str] | None) -> int:
        transport = httpx.ASGITransport(app=app)
        async with httpx.AsyncClient(transport=transport, base_url="http://127.0.0.1") as api:
            headers = {"X-CSRF-Token": access.csrf(sid)}
            return (await api.post(url, headers=headers, data=data)).status_code

    try:
        assert server.run(open_two).result(timeout=30) == ("meal-1", "meal-2")
        ARMED.set()
        slow = server.run(lambda: post(f"/s/meal-2/{path}", "meal-2", form))
        assert ENTERED.wait(timeout=10), "meal 2's commit never began"
        clicked = time.perf_counter()
        stop = server.run(lambda: post("/api/sessions/meal-1/stop", "meal-1", None))
        assert stop.result(timeout=10) == 200
        answered = time.perf_counter() - clicked
        assert slow.result(timeout=10 + 2 * SLOW_S) == 303
    finally:
        ARMED.clear()
        server.run(hub.close).result(timeout=30)
        server.stop()
    assert answered < ANSWERED_WITHIN_S, f"meal 1's STOP took {answered:.3f} s"
    # The slow commits were only slow: meal 2's log has them, after its opening's.
    with SessionLog.open(tmp_path / "meal-2.db") as log:
        late = [e.kind for e in log.events() if e.kind in ("knob_target", "person_settings")]
    assert late[-len(kinds) :] == kinds
