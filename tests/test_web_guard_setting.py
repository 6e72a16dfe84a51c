"""One guard window: the person's ``stop_guard_s`` holds the page's answers and the robot.

The page refuses answers for the person's window after STOP (front), and the
robot wrapper refuses to start a motion within a window of its own. Were the
two different, a person who set a longer window would see their answers held
while a motion could still start at the shorter default.
"""

from __future__ import annotations

import asyncio
import time
from pathlib import Path

import pytest

pytest.importorskip("fastapi")

from biteask.web.hub import STOP_ANSWER_S, HubSettings, SessionHub
from biteask.web.person import PersonSettings


def test_the_robots_window_is_the_persons(tmp_path: Path) -> None:
    hub = SessionHub(tmp_path, HubSettings())
    sid = hub.open_new()  # opened, not started: no event loop, no robot motion
    live = hub.get(sid)
    try:
        asyncio.run(live.set_person(PersonSettings(stop_guard_s=12.5)))
        assert live.front.stop_guard_s() == 12.5
        assert live.robot.guard_s() == 12.5
        asyncio.run(live.set_person(PersonSettings(stop_guard_s=1.0)))
        assert live.robot.guard_s() == 1.0
    finally:
        hub._close(live)


class _OutOfReach:
    """A robot whose cancel waits for a reconnect (a dropped link) until ``back`` is set."""

    def __init__(self) -> None:
        self.back: asyncio.Event | None = None
        self.cancelled = 0

    async def cancel(self) -> None:
        assert self.back is not None
        await self.back.wait()
        self.cancelled += 1


def test_a_stop_with_the_robot_out_of_reach_is_answered_at_once(tmp_path: Path) -> None:
    # The rosbridge robot's cancel waits for the reconnect (up to its connect timeout):
    # the press is answered within STOP_ANSWER_S, the window is on, the cancel goes on.
    hub = SessionHub(tmp_path, HubSettings())
    live = hub.get(hub.open_new())
    robot = _OutOfReach()
    live.robot = robot  # type: ignore[assignment]

    async def scenario() -> tuple[dict[str, object], float, float, int, int]:
        robot.back = asyncio.Event()
        started = time.monotonic()
        press = await asyncio.wait_for(hub.stop(live.sid), 10 * STOP_ANSWER_S)
        took, held = time.monotonic() - started, live.front.held_for()
        before = robot.cancelled
        robot.back.set()  # the link is back: the pending cancel goes out
        for _ in range(100):
            await asyncio.sleep(0.01)
        return press, took, held, before, robot.cancelled

    try:
        press, took, held, before, after = asyncio.run(scenario())
    finally:
        hub._close(live)
    assert press["cancel_pending"] is True and "cancel_ms" not in press
    assert STOP_ANSWER_S <= took < 10 * STOP_ANSWER_S
    assert held > 0  # the guard window started with the press
    assert (before, after) == (0, 1)
