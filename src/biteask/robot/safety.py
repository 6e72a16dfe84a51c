"""The two checks every motion passes: the guard window after STOP, and no goal left on the robot.

:func:`motion_allowed` is the one place that says whether a motion may start
now, given when STOP was last pressed: not within ``guard_s`` seconds of it (a
tremor or a panicked second press must not restart the arm). :func:`settle`
is what a session does when the robot's link dropped while a goal may be
active, and when it resumes after a crash with a command that has no outcome:
cancel every goal of the session, again and again, until the robot itself
reports that it is connected and has no goal. Only then is the person asked
anything that could send a new goal ("Try again?", "Did I get it?"), so at most
one goal is ever in flight. It does not try for ever: after
:data:`SETTLE_GIVE_UP_S` seconds without the robot's word it raises
:class:`~biteask.robot.base.RobotUnreachable`, which the session turns into the
"robot unreachable" screen (STOP stays; the person can end the meal, or try
again). The invariants are written out in docs/session.md ("Safety model").
"""

from __future__ import annotations

import asyncio
import itertools
from collections.abc import Awaitable, Callable
from typing import Protocol, runtime_checkable

from biteask.robot.base import AcquisitionOutcome, Robot, RobotDisconnected, RobotUnreachable

#: The guard window's default, seconds after STOP in which no motion starts and
#: no answer is taken (the person's ``stop_guard_s`` overrides it on the page).
GUARD_S = 3.0
#: Seconds between two looks at a robot whose link dropped.
SETTLE_INTERVAL_S = 0.5
#: Seconds :func:`settle` keeps cancelling a robot that gives no word (out of reach, or a
#: look that hangs) before it gives up with RobotUnreachable. With the page's message shown at
#: once, a person sees a question or "the robot cannot be reached" within 15 s of a fresh stack.
SETTLE_GIVE_UP_S = 12.0


def motion_allowed(now: float, stopped_at: float | None, guard_s: float = GUARD_S) -> bool:
    """Whether a motion may start at ``now``: never within ``guard_s`` s after STOP.

    >>> motion_allowed(10.0, None), motion_allowed(10.0, 9.0), motion_allowed(10.0, 6.5)
    (True, False, True)
    """
    return stopped_at is None or now - stopped_at >= guard_s


async def settle(
    robot: Robot,
    pause: Callable[[float], Awaitable[None]] = asyncio.sleep,
    interval_s: float = SETTLE_INTERVAL_S,
    give_up_s: float | None = None,
) -> int:
    """Cancel every goal until the robot reports connected and idle; how many looks it took.

    A robot out of reach raises :class:`RobotDisconnected` from ``cancel``; it
    is tried again after ``interval_s`` (the rosbridge robot reconnects, and the
    first thing it sends on the new connection is the cancel). Each look is cut
    off at the deadline: after ``give_up_s`` seconds (default
    :data:`SETTLE_GIVE_UP_S`, on the loop's clock) this raises
    :class:`RobotUnreachable`. While it runs, the person's screen shows STOP.
    """
    loop = asyncio.get_running_loop()
    limit = SETTLE_GIVE_UP_S if give_up_s is None else give_up_s
    deadline = loop.time() + limit
    problem = "no answer"
    for looks in itertools.count(1):
        try:
            async with asyncio.timeout_at(deadline):
                await robot.cancel()
                status = await robot.status()
            if status.connected and not status.busy:
                return looks
            problem = "it still reports a goal" if status.connected else "it is not connected"
        except RobotDisconnected as exc:
            problem = str(exc)
        except TimeoutError:
            pass
        if loop.time() + interval_s >= deadline:
            raise RobotUnreachable(
                f"the robot gave no word for {limit:g} s after {looks} looks ({problem})"
            )
        await pause(interval_s)
    raise AssertionError("unreachable")


@runtime_checkable
class Settles(Protocol):
    """A robot wrapper that settles its robot itself (the web page's: STOP on screen meanwhile)."""

    async def settle(self, food: str, action: str, key: str) -> int:
        """:func:`settle` the robot after the command ``key`` (``food``, ``action``) was lost."""
        ...


@runtime_checkable
class CountsStops(Protocol):
    """A robot that counts the person's STOPs: a session compares it across an outage.

    The page's guarded robot does (its ``cancel`` is the person's STOP, or a lost
    page); a bare robot does not, since :func:`settle` cancels it too.
    """

    @property
    def stops(self) -> int:
        """How many STOPs there were."""
        ...


def stops_of(robot: Robot) -> int:
    """``robot.stops`` if the robot counts its STOPs, else 0 (a STOP then goes unseen)."""
    return robot.stops if isinstance(robot, CountsStops) else 0


@runtime_checkable
class Recalls(Protocol):
    """A robot that can say how a past attempt ended (the simulated one; a real arm cannot)."""

    def recall(self, food: str, action: str, key: str) -> AcquisitionOutcome | None:
        """The outcome of the attempt ``key``, or None if this robot cannot know it."""
        ...


def recalled(robot: Robot, food: str, action: str, key: str) -> AcquisitionOutcome | None:
    """``robot.recall(...)`` if the robot can recall, else None (the person is asked)."""
    return robot.recall(food, action, key) if isinstance(robot, Recalls) else None
