"""The robot as the page sees it: STOP on screen during every motion, and no motion without a page.

:class:`PageGuardedRobot` wraps the session's robot. Before a motion starts
it waits until the person's page is there (a heartbeat within
``heartbeat_timeout`` seconds): the robot never moves toward someone whose
screen cannot show STOP. While the robot moves, the screen shows STOP; if the
heartbeats stop (the tablet slept, the browser closed, the network went), the
robot is stopped (:meth:`Robot.cancel`), which the engine handles as a STOP:
the person is asked Resume or Back when the page is back.

If the robot's link drops while a goal is out, the screen keeps STOP and says
the robot may still be moving while the robot is settled (every goal
cancelled, until it reports none: :func:`~biteask.robot.safety.settle`); only
then does the engine offer "Try again?". A motion never starts within the
guard window after a STOP (:func:`~biteask.robot.safety.motion_allowed`).
"""

from __future__ import annotations

import asyncio
import contextlib
import time
from collections.abc import Callable

from biteask.live.log import SessionLog
from biteask.robot.base import (
    AcquisitionOutcome,
    AcquisitionStatus,
    Attempt,
    Robot,
    RobotDisconnected,
    RobotStatus,
    RobotUnreachable,
)
from biteask.robot.safety import GUARD_S, motion_allowed, recalled, settle
from biteask.web.front import WebFrontEnd, bite_of

#: How often the watchdog looks at the heartbeat during a motion, seconds.
WATCH_INTERVAL_S = 0.1


class PageGuardedRobot:
    """A :class:`~biteask.robot.base.Robot` that moves only while the person's page is alive."""

    def __init__(
        self,
        robot: Robot,
        front: WebFrontEnd,
        log: SessionLog,
        heartbeat_timeout: float,
        clock: Callable[[], float] = time.monotonic,
        guard_s: Callable[[], float] = lambda: GUARD_S,
        *,
        resumed: bool = False,
    ) -> None:
        self.robot = robot
        self.name = robot.name
        self.front = front
        self.log = log
        self.heartbeat_timeout = heartbeat_timeout
        self._clock = clock
        self._last_beat: float | None = None
        self._beat = asyncio.Event()
        #: The person's guard window after STOP (a callable: their settings of the moment).
        self.guard_s = guard_s
        # A server restarted mid-meal may have died just after a STOP: the window counts from now.
        self._stopped_at: float | None = clock() if resumed else None
        self._stops = 0

    @property
    def stops(self) -> int:
        """How many STOPs (the person's, or a lost page's) this robot was given."""
        return self._stops

    def beat(self) -> None:
        """The page is alive (one heartbeat)."""
        self._last_beat = self._clock()
        self._beat.set()

    def page_alive(self) -> bool:
        """Whether a heartbeat came within ``heartbeat_timeout`` seconds."""
        last = self._last_beat
        return last is not None and self._clock() - last <= self.heartbeat_timeout

    async def _wait_for_page(self) -> None:
        while not self.page_alive():
            self._beat.clear()
            await self._beat.wait()

    async def _wait_for_guard(self) -> None:
        # Woken by nothing: the window is short, and a second STOP only lengthens it.
        while not motion_allowed(self._clock(), self._stopped_at, self.guard_s()):
            await asyncio.sleep(WATCH_INTERVAL_S)

    async def acquire(
        self,
        food: str,
        action: str,
        item_id: str | None = None,
        *,
        attempt: Attempt | None = None,
    ) -> AcquisitionOutcome:
        """Wait for the page and the guard window, show STOP, move; stop if the page goes."""
        await self._wait_for_page()
        await self._wait_for_guard()
        named = attempt.key if attempt is not None else item_id
        self.front.motion_started(food, action, None if named is None else bite_of(named))
        sent = _Sent(attempt)
        moving = asyncio.ensure_future(self._move(food, action, item_id, sent.attempt))
        try:
            while not moving.done():
                await asyncio.wait({moving}, timeout=WATCH_INTERVAL_S)
                if not moving.done() and not self.page_alive():
                    await self.log.append_async(
                        "heartbeat_lost",
                        {"item_id": item_id, "timeout_s": self.heartbeat_timeout},
                    )
                    self._stops += 1
                    await self.robot.cancel()
                    await moving
            return moving.result()
        except RobotDisconnected:
            if sent.sent:
                # STOP stays on screen until the robot reports no goal (or a bounded wait ends).
                self.front.robot_may_move()
                await self._settle()
            raise
        finally:
            if not moving.done():
                # The session itself was cancelled (a server shutting down): stop the arm.
                await self.robot.cancel()
            self.front.motion_ended()

    async def _move(
        self, food: str, action: str, item_id: str | None, attempt: Attempt | None
    ) -> AcquisitionOutcome:
        # A STOP that came after the guard check but before the goal went out stops it here.
        if not motion_allowed(self._clock(), self._stopped_at, self.guard_s()):
            return AcquisitionOutcome(AcquisitionStatus.CANCELED, "STOP before the goal went out")
        return await self.robot.acquire(food, action, item_id, attempt=attempt)

    async def cancel(self) -> None:
        """STOP: cancel every goal of the robot; no motion starts in the guard window."""
        self._stopped_at = self._clock()
        self._stops += 1
        # A robot out of reach: the session's settle keeps cancelling while a goal may be out.
        with contextlib.suppress(RobotDisconnected):
            await self.robot.cancel()

    def recall(self, food: str, action: str, key: str) -> AcquisitionOutcome | None:
        """The robot's own word on a past attempt, if it has one."""
        return recalled(self.robot, food, action, key)

    async def settle(self, food: str, action: str, key: str) -> int:
        """Settle the robot after a lost command: STOP on screen (it may move) until it is done."""
        self.front.motion_started(food, action, bite_of(key))
        self.front.robot_may_move()
        try:
            return await self._settle()
        finally:
            self.front.motion_ended()

    async def _settle(self) -> int:
        """:func:`settle` the robot; one that stays out of reach is said so on the page."""
        try:
            return await settle(self.robot)
        except RobotUnreachable:
            self.front.robot_unreachable()  # STOP stays; the engine asks what now
            raise

    async def status(self) -> RobotStatus:
        """The robot's own status."""
        return await self.robot.status()


class _Sent:
    """An attempt whose ``sent`` is also noted here (the page keeps STOP once a goal is out)."""

    def __init__(self, attempt: Attempt | None) -> None:
        self.sent = attempt is None  # a caller that names no attempt: assume the goal went out
        self._outer = attempt
        self.attempt = None if attempt is None else Attempt(attempt.key, self._mark)

    def _mark(self) -> None:
        self.sent = True
        if self._outer is not None:
            self._outer.sent()
