"""The page's guard on the robot, alone: no motion without a heartbeat, a lost page stops the robot.

:class:`~biteask.web.motion.PageGuardedRobot` is given a fake clock (the
heartbeat's age is the test's to set) and a fake robot whose motion lasts
until the test ends it or someone cancels it. The watchdog itself looks
every ``WATCH_INTERVAL_S`` (0.1 s) of real time.
"""

from __future__ import annotations

import asyncio
from collections.abc import Callable, Coroutine
from pathlib import Path
from typing import Any, TypeVar

import pytest

from biteask.live.log import SessionLog
from biteask.robot.base import (
    AcquisitionOutcome,
    AcquisitionStatus,
    Attempt,
    RobotDisconnected,
    RobotStatus,
)
from biteask.robot.safety import GUARD_S
from biteask.web.front import WebFrontEnd
from biteask.web.motion import WATCH_INTERVAL_S, PageGuardedRobot

T = TypeVar("T")
TIMEOUT_S = 4.0
ITEM = "bite-2/t-1"


def run(test: Callable[[], Coroutine[Any, Any, T]]) -> T:
    return asyncio.run(test())


class FakeClock:
    """Seconds that pass only when the test says so."""

    def __init__(self) -> None:
        self.now = 100.0

    def __call__(self) -> float:
        return self.now


class HeldRobot:
    """A robot whose motion lasts until :meth:`finish` or :meth:`cancel`."""

    name = "held"

    def __init__(self) -> None:
        self.commands: list[tuple[str, str, str | None]] = []
        self.cancels = 0
        self._done: asyncio.Future[AcquisitionStatus] | None = None

    async def acquire(
        self,
        food: str,
        action: str,
        item_id: str | None = None,
        *,
        attempt: Attempt | None = None,
    ) -> AcquisitionOutcome:
        self.commands.append((food, action, item_id))
        if attempt is not None:
            attempt.sent()
        self._done = asyncio.get_running_loop().create_future()
        return AcquisitionOutcome(await self._done)

    def finish(self) -> None:
        assert self._done is not None
        self._done.set_result(AcquisitionStatus.SUCCESS)

    async def cancel(self) -> None:
        self.cancels += 1
        if self._done is not None and not self._done.done():
            self._done.set_result(AcquisitionStatus.CANCELED)

    async def status(self) -> RobotStatus:
        return RobotStatus(connected=True, busy=self._done is not None and not self._done.done())


def _guarded(tmp_path: Path) -> tuple[PageGuardedRobot, HeldRobot, FakeClock, SessionLog]:
    robot, clock = HeldRobot(), FakeClock()
    log = SessionLog.create(tmp_path / "meal.db", {})
    return PageGuardedRobot(robot, WebFrontEnd(), log, TIMEOUT_S, clock=clock), robot, clock, log


def _kind(guarded: PageGuardedRobot) -> str:
    """What the page shows now (a function: the screen changes between two looks)."""
    return guarded.front.screen.kind


async def _watch(rounds: float = 3) -> None:
    """Long enough for the watchdog to look ``rounds`` times."""
    await asyncio.sleep(WATCH_INTERVAL_S * rounds)


def test_the_robot_does_not_move_before_the_pages_first_heartbeat(tmp_path: Path) -> None:
    async def go() -> None:
        guarded, robot, _, log = _guarded(tmp_path)
        moving = asyncio.ensure_future(guarded.acquire("banana", "skewer", ITEM))
        await _watch()
        assert robot.commands == [] and _kind(guarded) == "working"
        guarded.beat()
        await asyncio.sleep(0.01)
        assert robot.commands == [("banana", "skewer", ITEM)]
        screen = guarded.front.screen
        assert (screen.kind, screen.motion, screen.bite) == ("motion", ("banana", "skewer"), 2)
        robot.finish()
        assert (await moving).status is AcquisitionStatus.SUCCESS
        assert _kind(guarded) == "working"
        assert log.events("heartbeat_lost") == []
        log.close()

    run(go)


def test_a_heartbeat_older_than_the_timeout_does_not_let_it_move(tmp_path: Path) -> None:
    async def go() -> None:
        guarded, robot, clock, log = _guarded(tmp_path)
        guarded.beat()
        clock.now += TIMEOUT_S + 0.5  # the tablet slept
        assert not guarded.page_alive()
        moving = asyncio.ensure_future(guarded.acquire("banana", "skewer", ITEM))
        await _watch()
        assert robot.commands == []
        guarded.beat()
        await asyncio.sleep(0.01)
        assert len(robot.commands) == 1
        robot.finish()
        await moving
        log.close()

    run(go)


def test_heartbeats_in_time_let_the_motion_finish(tmp_path: Path) -> None:
    async def go() -> None:
        guarded, robot, clock, log = _guarded(tmp_path)
        guarded.beat()
        moving = asyncio.ensure_future(guarded.acquire("banana", "skewer", ITEM))
        for _ in range(5):  # 5 x 3.5 s of motion, a beat before each timeout
            await _watch(1.5)
            clock.now += TIMEOUT_S - 0.5
            guarded.beat()
        robot.finish()
        assert (await moving).status is AcquisitionStatus.SUCCESS
        assert robot.cancels == 0 and log.events("heartbeat_lost") == []
        log.close()

    run(go)


def test_a_lost_heartbeat_during_motion_stops_the_robot_and_is_logged(tmp_path: Path) -> None:
    async def go() -> None:
        guarded, robot, clock, log = _guarded(tmp_path)
        guarded.beat()
        moving = asyncio.ensure_future(guarded.acquire("banana", "skewer", ITEM))
        await _watch()
        assert _kind(guarded) == "motion" and robot.cancels == 0
        clock.now += TIMEOUT_S  # exactly the timeout: still alive
        await _watch()
        assert robot.cancels == 0
        clock.now += 0.01  # past it: the page is gone
        outcome = await asyncio.wait_for(moving, 1.0)
        assert outcome.status is AcquisitionStatus.CANCELED and robot.cancels == 1
        lost = log.events("heartbeat_lost")
        assert [e.data for e in lost] == [{"item_id": ITEM, "timeout_s": TIMEOUT_S}]
        assert _kind(guarded) == "working"
        log.close()

    run(go)


def test_stop_cancels_the_robots_goal(tmp_path: Path) -> None:
    async def go() -> None:
        guarded, robot, _, log = _guarded(tmp_path)
        guarded.beat()
        moving = asyncio.ensure_future(guarded.acquire("banana", "scoop", ITEM))
        await asyncio.sleep(0.01)
        await guarded.cancel()
        assert (await moving).status is AcquisitionStatus.CANCELED
        assert robot.cancels == 1 and log.events("heartbeat_lost") == []
        assert (await guarded.status()).busy is False
        log.close()

    run(go)


def test_a_session_cancelled_mid_motion_stops_the_robot(tmp_path: Path) -> None:
    async def go() -> None:
        guarded, robot, _, log = _guarded(tmp_path)
        guarded.beat()
        moving = asyncio.ensure_future(guarded.acquire("banana", "skewer", ITEM))
        await asyncio.sleep(0.01)
        moving.cancel()  # the server shutting down
        await asyncio.gather(moving, return_exceptions=True)
        assert robot.cancels == 1 and _kind(guarded) == "working"
        log.close()

    run(go)


class DroppingRobot(HeldRobot):
    """Its link drops once the goal is out; it reports busy for ``busy_looks`` looks after."""

    def __init__(self, guarded_front: WebFrontEnd, busy_looks: int) -> None:
        super().__init__()
        self.front = guarded_front
        self.busy_looks = busy_looks
        self.screens: list[tuple[str, bool]] = []

    async def acquire(
        self,
        food: str,
        action: str,
        item_id: str | None = None,
        *,
        attempt: Attempt | None = None,
    ) -> AcquisitionOutcome:
        if attempt is not None:
            attempt.sent()
        raise RobotDisconnected("link dropped")

    async def status(self) -> RobotStatus:
        # What the person sees while the robot is looked at.
        self.screens.append((self.front.screen.kind, self.front.screen.may_move))
        self.busy_looks -= 1
        return RobotStatus(connected=True, busy=self.busy_looks >= 0)


def test_a_dropped_link_keeps_stop_on_screen_until_the_robot_reports_no_goal(
    tmp_path: Path,
) -> None:
    async def go() -> None:
        front = WebFrontEnd()
        robot = DroppingRobot(front, busy_looks=2)
        log = SessionLog.create(tmp_path / "meal.db", {})
        guarded = PageGuardedRobot(robot, front, log, TIMEOUT_S, clock=FakeClock())
        guarded.beat()
        with pytest.raises(RobotDisconnected):
            await guarded.acquire("banana", "skewer", attempt=Attempt(ITEM))
        # STOP and "may still be moving" on each look; cancelled each time; then no STOP.
        assert robot.screens == [("motion", True)] * 3 and robot.cancels == 3
        assert front.screen.kind == "working" and not front.screen.may_move
        log.close()

    run(go)


def test_no_motion_starts_within_the_guard_window_after_stop(tmp_path: Path) -> None:
    async def go() -> None:
        guarded, robot, clock, log = _guarded(tmp_path)
        guarded.beat()
        await guarded.cancel()  # STOP at 100.0; the window is GUARD_S = 2 s
        moving = asyncio.ensure_future(guarded.acquire("banana", "skewer", ITEM))
        clock.now += GUARD_S - 0.01
        guarded.beat()
        await _watch()
        assert robot.commands == []
        clock.now += 0.01
        guarded.beat()
        await _watch()
        assert len(robot.commands) == 1
        robot.finish()
        await moving
        log.close()

    run(go)
