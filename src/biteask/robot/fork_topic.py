"""The robot's food-on-fork report over rosbridge: the first detection after an acquisition.

ada_feeding's food-on-fork node (``ada_feeding_perception/food_on_fork_detection.py``,
``FoodOnForkDetectionNode``) publishes ``FoodOnForkDetection`` messages on its
topic only while its ``SetBool`` toggle service has turned it on
(``FoodOnForkDetectionNode.run`` skips publishing while ``is_on`` is false). A
:class:`ForkReader` (the mapping's ``[fork]`` table) subscribes once, and after
each acquisition turns detection on, takes the first message that comes, and
turns it off again. A report is a probability only at ``status == SUCCESS``;
any other status, no toggle service (the stack has no detector), no message in
time, or a dropped link give None: the report is the robot's extra word, and
the acquisition's outcome stands without it.
"""

from __future__ import annotations

import asyncio
import concurrent.futures
import contextlib
from collections.abc import Awaitable, Callable
from typing import Any

from biteask.robot.base import RobotDisconnected
from biteask.robot.mapping import ForkDetection

__all__ = ["ForkReader"]

Values = dict[str, Any]
Reply = concurrent.futures.Future[Values | None]
#: How the reader calls a service (name, type, request) and awaits its reply (None: failed).
Call = Callable[[str, str, Values], Reply]
Await = Callable[[Reply, str], Awaitable[Values | None]]


class ForkReader:
    """The food-on-fork detection topic of one rosbridge robot (``roslibpy`` given)."""

    def __init__(self, roslibpy: Any, detection: ForkDetection) -> None:
        self._roslibpy = roslibpy
        self.detection = detection
        self._topic: Any = None
        self._loop: asyncio.AbstractEventLoop | None = None
        self._waiters: list[asyncio.Future[Values]] = []

    async def read(self, ros: Any, call: Call, reply: Await) -> float | None:
        """The first detection published from now on, as a probability (None: no report)."""
        fork = self.detection
        self._loop = asyncio.get_running_loop()
        waiter: asyncio.Future[Values] = self._loop.create_future()
        self._waiters.append(waiter)
        if self._topic is None:
            self._topic = self._roslibpy.Topic(ros, fork.topic, fork.type, queue_length=1)
            self._topic.subscribe(self._arrived)
        toggled = False
        try:
            if fork.toggle is not None:
                answer = await reply(
                    call(fork.toggle, fork.toggle_type, {"data": True}), fork.toggle
                )
                if answer is None or answer.get("success") is False:
                    return None  # no such service: this stack has no food-on-fork detector
                toggled = True
            message = await asyncio.wait_for(waiter, fork.timeout_s)
        except (TimeoutError, RobotDisconnected):
            return None
        finally:
            with contextlib.suppress(ValueError):
                self._waiters.remove(waiter)
            if toggled and fork.toggle is not None:
                # Off again, not awaited: the detector need not run between bites.
                with contextlib.suppress(RobotDisconnected):
                    call(fork.toggle, fork.toggle_type, {"data": False})
        return fork.probability_of(message)

    def _arrived(self, message: Any) -> None:
        # Runs on roslibpy's thread: the message goes to every read() waiting now.
        loop, waiting = self._loop, list(self._waiters)
        if loop is None or not waiting:
            return
        with contextlib.suppress(RuntimeError):  # the session's loop has ended
            for future in waiting:
                loop.call_soon_threadsafe(_settle, future, dict(message))


def _settle(future: asyncio.Future[Values], value: Values) -> None:
    if not future.done():
        future.set_result(value)
