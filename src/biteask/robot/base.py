"""The robot side of a live session: the :class:`Robot` protocol and what it reports.

A robot is asked for one thing: acquire this food with this action. It answers
with an :class:`AcquisitionOutcome` whose status values are those of the
``ada_feeding_msgs/action/AcquireFood`` result, so a real feeding robot's
answer passes through unchanged and the simulated one speaks the same words.
With it may come the robot's own food-on-fork probability after the attempt
(``food_on_fork``: ada_feeding's ``FoodOnForkDetection``; the simulated robot
draws one from :class:`~biteask.robot.fork_report.ForkReportModel`).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field
from enum import IntEnum
from typing import Protocol, runtime_checkable


class AcquisitionStatus(IntEnum):
    """How an acquisition ended: the status constants of ``AcquireFood``'s result."""

    SUCCESS = 0
    PLANNING_FAILED = 1
    MOTION_FAILED = 2
    CANCELED = 3
    PERCEPTION_FAILED = 4
    ACTION_NOT_TAKEN = 5
    UNKNOWN = 99


@dataclass(frozen=True)
class AcquisitionOutcome:
    """The robot's report of one attempt: its status and, for a person or a log, a detail.

    ``food_on_fork`` is the robot's probability in [0, 1] that the fork holds
    food after the attempt, or None where the robot reports none (no
    detector, a detector error, a stopped motion).
    """

    status: AcquisitionStatus
    detail: str = ""
    food_on_fork: float | None = None

    @property
    def succeeded(self) -> bool:
        """Whether the robot says it got the bite (status SUCCESS).

        >>> AcquisitionOutcome(AcquisitionStatus.SUCCESS).succeeded
        True
        >>> AcquisitionOutcome(AcquisitionStatus.CANCELED, "stopped").succeeded
        False
        """
        return self.status is AcquisitionStatus.SUCCESS


@dataclass(frozen=True)
class RobotStatus:
    """Whether the robot is reachable and whether an acquisition is in flight."""

    connected: bool
    busy: bool
    detail: str = ""


def _nothing() -> None:
    return None


@dataclass(frozen=True)
class Attempt:
    """Which attempt of the meal a command is, and how the robot says its goal has gone out.

    ``key`` is the session's key of the attempt (``bite-1/t-2/robot-2``): the
    simulated robot keys its random draw by it, a page shows the bite it names.
    ``sent`` is called once, when the goal that moves the arm has been handed to
    the robot: the session logs the command as sent then, so a command logged
    but never sent is known for what it is after a crash. ``plate`` names the
    foods on the plate, when the session knows them (a segmentation that takes
    labels is given them).
    """

    key: str
    sent: Callable[[], None] = field(default=_nothing, compare=False)
    plate: tuple[str, ...] = ()


class RobotDisconnected(Exception):
    """The robot went away (its connection dropped): the session tells the person, stops safely."""


class RobotUnreachable(RobotDisconnected):
    """The robot stayed out of reach past a bounded time while a goal may be active."""


class RobotRefused(Exception):
    """The robot refused the goal: nothing moved, and it was no attempt.

    ada_feeding rejects a goal while another is active or its watchdog is not OK
    (``create_action_servers.py`` ``get_goal_callback``); rosbridge says an action
    with no server has none. The message says which and why.
    """


@runtime_checkable
class Robot(Protocol):
    """What a live session needs from a robot.

    ``acquire`` attempts one bite and returns how it ended (``attempt`` says
    which one, and is told when the goal has gone out); ``cancel`` (STOP)
    cancels every goal of this session, also one a dropped connection left
    behind, after which an in-flight ``acquire`` returns CANCELED; ``status``
    says whether the robot is reachable and whether it may have a goal active
    (``busy``: a session sends no new goal until the robot reports none). A
    robot that loses its connection raises :class:`RobotDisconnected` from any
    of them.
    """

    name: str

    async def acquire(
        self,
        food: str,
        action: str,
        item_id: str | None = None,
        *,
        attempt: Attempt | None = None,
    ) -> AcquisitionOutcome:
        """Attempt to acquire ``food`` with ``action`` (optionally the item ``item_id``)."""
        ...

    async def cancel(self) -> None:
        """STOP: cancel every goal of this session (in flight, or left by a dropped link)."""
        ...

    async def status(self) -> RobotStatus:
        """Whether the robot is connected and busy."""
        ...
