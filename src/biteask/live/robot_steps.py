"""The robot's part of a live session: each attempt, a stopped motion, and the outcome.

An attempt is a robot command, logged before it is sent, and the robot's
report, logged when it comes. When the report is CANCELED (the person pressed
STOP, or the page's heartbeat was lost and the motion was stopped), the
attempt neither got nor missed the bite: the person is asked what now,
**Resume** (the same food and action again) or **Back** (they choose the food
and the action themselves), and the timestep goes on with a new attempt. The
keys say which attempt a step belongs to: the first attempt of a timestep is
``bite-1/t-2/robot`` (as before there was a second), the next
``bite-1/t-2/robot-2``, its stop question ``bite-1/t-2/robot-2/stopped``.
"""

from __future__ import annotations

import itertools
from collections.abc import Mapping
from typing import Any

from biteask.foods import FoodCatalog
from biteask.live.log import SessionLog
from biteask.live.questions import (
    RESUME,
    Question,
    Reply,
    action_question,
    confirm_question,
    outcome_words,
    place_on_plate,
    question_id,
    stopped_question,
)
from biteask.live.session_data import SessionSettings
from biteask.robot.base import AcquisitionOutcome, AcquisitionStatus, Robot, RobotDisconnected
from biteask.spec import QueryType
from biteask.workload import PastQuery


def attempt_key(number: int, timestep: int, attempt: int) -> str:
    """The key of a timestep's ``attempt``-th robot command (the first keeps the plain key).

    >>> attempt_key(1, 2, 1), attempt_key(1, 2, 3)
    ('bite-1/t-2/robot', 'bite-1/t-2/robot-3')
    """
    about = "robot" if attempt == 1 else f"robot-{attempt}"
    return question_id(number, timestep, about)


class RobotSteps:
    """The session's robot steps (a mixin of :class:`~biteask.live.session.Session`)."""

    log: SessionLog
    robot: Robot
    catalog: FoodCatalog
    settings: SessionSettings
    history: list[PastQuery]
    clock: int

    async def _ask(self, question: Question) -> Reply:
        raise NotImplementedError

    async def _ask_food(self, base: str, guess: str, plate: list[str]) -> str:
        raise NotImplementedError

    async def _trouble(self, key: str, error: str, words: str) -> None:
        raise NotImplementedError

    async def _tell(self, message: str) -> None:
        raise NotImplementedError

    async def _attempt(self, number: int, timestep: int, food: str, action: str) -> bool:
        """The timestep's attempts until one ends (not stopped); whether it got the bite."""
        for attempt in itertools.count(1):
            key = attempt_key(number, timestep, attempt)
            done = self.log.find(f"{key}/outcome")
            if done is not None:
                self._replay_confirm(done.data)
                return bool(done.data["succeeded"])
            outcome = await self._command(number, key, food, action)
            if outcome is not None and outcome.status is AcquisitionStatus.CANCELED:
                food, action = await self._after_stop(number, timestep, key, food, action)
                continue
            return await self._outcome(number, timestep, key, food, outcome)
        raise AssertionError("unreachable")

    async def _command(
        self, number: int, key: str, food: str, action: str
    ) -> AcquisitionOutcome | None:
        """Send the command (logged first) and log the report; None if a restart lost it."""
        if self.log.find(key) is None:
            item = f"bite-{number}"
            self.log.append(
                "robot_command",
                {"robot": self.robot.name, "food": food, "action": action, "item_id": item},
                key=key,
            )
            outcome = await self._acquire(key, food, action, item)
            self.log.append(
                "robot_outcome",
                {
                    "status": outcome.status.name,
                    "code": int(outcome.status),
                    "detail": outcome.detail,
                    "succeeded": outcome.succeeded,
                },
                key=f"{key}/robot",
            )
            return outcome
        logged = self.log.find(f"{key}/robot")
        if logged is None:
            # Sent before a restart, its report never logged: not sent again.
            return None
        return AcquisitionOutcome(AcquisitionStatus(logged.data["code"]), logged.data["detail"])

    async def _after_stop(
        self, number: int, timestep: int, key: str, food: str, action: str
    ) -> tuple[str, str]:
        """A stopped motion: Resume keeps the food and action, Back lets the person choose."""
        reply = await self._ask(stopped_question(f"{key}/stopped", food, action))
        if reply.value == RESUME:
            return food, action
        decided = self.log.find(f"{question_id(number, timestep, 'm1')}/decision")
        plate = list(decided.data["plate"]) if decided is not None else []
        self.history.append(PastQuery(QueryType.LABEL, self.clock))
        food = await self._ask_food(f"{key}/back/m1", food, plate)
        self.history.append(PastQuery(QueryType.ACTION, self.clock))
        question = action_question(f"{key}/back/m2", food, action, self.catalog.actions)
        return food, (await self._ask(question)).value

    async def _outcome(
        self, number: int, timestep: int, key: str, food: str, outcome: AcquisitionOutcome | None
    ) -> bool:
        # Without the robot's word (a restart after the command), the person says.
        ask_person = self.settings.outcome == "person" or outcome is None
        if ask_person:
            self.history.append(PastQuery(QueryType.CONFIRM, self.clock))
            question = confirm_question(question_id(number, timestep, "outcome"), food)
            got = (await self._ask(question)).value == "yes"
        else:
            assert outcome is not None
            got = outcome.succeeded
        self.log.append(
            "outcome",
            {
                "bite": number,
                "timestep": timestep,
                "succeeded": got,
                "source": "person" if ask_person else "robot",
            },
            key=f"{key}/outcome",
        )
        image = self.log.find(f"bite-{number}/image")
        # Where the bite's item lies (the robot went for it, whatever it is called).
        where = None if image is None else place_on_plate(image.data["plate"], image.data["target"])
        await self._tell(outcome_words(got, food, where))
        return got

    def _replay_confirm(self, data: Mapping[str, Any]) -> None:
        # A replayed step still counts its "Did I get it?" in the workload history.
        if data["source"] == "person":
            self.history.append(PastQuery(QueryType.CONFIRM, self.clock))

    async def _acquire(self, key: str, food: str, action: str, item: str) -> AcquisitionOutcome:
        for attempt in range(1, 1_000_000):
            try:
                return await self.robot.acquire(food, action, item)
            except RobotDisconnected as exc:
                await self._trouble(
                    f"{key}/error-{attempt}", str(exc), "The robot is not connected."
                )
        raise AssertionError("unreachable")
