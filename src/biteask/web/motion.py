"""The robot as the page sees it: STOP on screen during every motion, and no motion without a page.

:class:`PageGuardedRobot` wraps the session's robot. Before a motion starts
it waits until the person's page is there (a heartbeat within
``heartbeat_timeout`` seconds): the robot never moves toward someone whose
screen cannot show STOP. While the robot moves, the screen shows STOP; if the
heartbeats stop (the tablet slept, the browser closed, the network went), the
robot is stopped (:meth:`Robot.cancel`), which the engine handles as a STOP:
the person is asked Resume or Back when the page is back.
"""

from __future__ import annotations

import asyncio
import time
from collections.abc import Callable

from biteask.live.log import SessionLog
from biteask.robot.base import AcquisitionOutcome, Robot, RobotStatus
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
    ) -> None:
        self.robot = robot
        self.name = robot.name
        self.front = front
        self.log = log
        self.heartbeat_timeout = heartbeat_timeout
        self._clock = clock
        self._last_beat: float | None = None
        self._beat = asyncio.Event()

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

    async def acquire(
        self, food: str, action: str, item_id: str | None = None
    ) -> AcquisitionOutcome:
        """Wait for the page, show STOP, move; stop the robot if the page goes away."""
        await self._wait_for_page()
        self.front.motion_started(food, action, None if item_id is None else bite_of(item_id))
        moving = asyncio.ensure_future(self.robot.acquire(food, action, item_id))
        try:
            while not moving.done():
                await asyncio.wait({moving}, timeout=WATCH_INTERVAL_S)
                if not moving.done() and not self.page_alive():
                    self.log.append(
                        "heartbeat_lost",
                        {"item_id": item_id, "timeout_s": self.heartbeat_timeout},
                    )
                    await self.robot.cancel()
                    await moving
            return moving.result()
        finally:
            if not moving.done():
                # The session itself was cancelled (a server shutting down): stop the arm.
                await self.robot.cancel()
            self.front.motion_ended()

    async def cancel(self) -> None:
        """STOP: cancel every goal of the robot."""
        await self.robot.cancel()

    async def status(self) -> RobotStatus:
        """The robot's own status."""
        return await self.robot.status()
