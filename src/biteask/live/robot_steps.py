"""The robot's part of a live session: each attempt, a stopped motion, and the outcome.

An attempt is a robot command, logged before it is sent (``robot_command``),
marked sent once the robot says its goal went out (``robot_sent``), and the
robot's report, logged when it comes (``robot_outcome``). A resumed session
that finds a command without a report cancels every goal first and waits until
the robot reports none (:func:`~biteask.robot.safety.settle`); then a command
that was sent is asked about ("Did I get it?"), and one never sent is marked
``robot_not_sent`` and sent: it was no attempt. A link that drops during a
motion is settled the same way before "Try again?" is offered; a STOP pressed
meanwhile makes it a stopped motion ("Stopped", Back first) once the robot is
back. A robot that stays out of reach past the settle's bound is logged
(``robot_unreachable``) and the person is told so and asked: look again (it
only cancels), or end the meal. A goal the robot refuses (``robot_refused``:
ada_feeding rejects one while another is active or its watchdog fails, or the
action has no server) is said in plain words ("The robot refused: …") and
is no attempt: nothing is counted, "Try again" sends it again. A resumed
session whose command's last try was refused (:func:`last_try`; each try
marks its own ``robot_sent``) asks that refusal's question again, never
"Did I get it?".

When the report is CANCELED (the person pressed STOP, or the page's
heartbeat was lost and the motion was stopped), the attempt neither got nor
missed the bite: the person is asked what now,
**Resume** (the same food and action again) or **Back** (they choose the food
and the action themselves), and the timestep goes on with a new attempt. The
keys say which attempt a step belongs to: the first attempt of a timestep is
``bite-1/t-2/robot`` (as before there was a second), the next
``bite-1/t-2/robot-2``, its stop question ``bite-1/t-2/robot-2/stopped``.

:class:`RobotSteps` is given what these steps need, by the session: its log,
robot, catalogue and settings, how to ask the person (the session's ``ask``
looks the answer up in the log first), how to tell them, and how to note a
question in the workload history. It is no part of the session's class.
"""

from __future__ import annotations

import itertools
from collections.abc import Awaitable, Callable, Mapping, Sequence
from dataclasses import dataclass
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
    retry_question,
    stopped_question,
    unreachable_question,
)
from biteask.live.session_data import SessionSettings
from biteask.robot.base import (
    AcquisitionOutcome,
    AcquisitionStatus,
    Attempt,
    Robot,
    RobotDisconnected,
    RobotRefused,
    RobotUnreachable,
)
from biteask.robot.safety import Settles, recalled, settle, stops_of
from biteask.spec import QueryType

NOT_CONNECTED = "The robot is not connected."
MAY_MOVE = "The robot is not connected. It may still be moving: use its emergency stop if it does."


def attempt_key(number: int, timestep: int, attempt: int) -> str:
    """The key of a timestep's ``attempt``-th robot command (the first keeps the plain key).

    >>> attempt_key(1, 2, 1), attempt_key(1, 2, 3)
    ('bite-1/t-2/robot', 'bite-1/t-2/robot-3')
    """
    about = "robot" if attempt == 1 else f"robot-{attempt}"
    return question_id(number, timestep, about)


#: How the steps ask the person: a question, its reply (a control ends the step).
Ask = Callable[[Question], Awaitable[Reply]]
#: How the steps ask which food it is: the question's id, the guess, the plate's foods.
AskFood = Callable[[str, str, Sequence[str]], Awaitable[str]]
#: How the steps tell the person something (it does not wait for them).
Tell = Callable[[str], Awaitable[None]]
#: How the steps note a question of this type in the session's workload history.
Note = Callable[[QueryType], None]


@dataclass(frozen=True)
class RobotSteps:
    """A timestep's robot attempts: each command, a stopped motion, the outcome.

    Everything is given, nothing inherited: ``ask`` and ``ask_food`` put a
    question to the person, ``tell`` shows a message, ``note`` counts a
    question in the workload history. The steps keep no state of their own;
    what happened is in ``log``.
    """

    log: SessionLog
    robot: Robot
    catalog: FoodCatalog
    settings: SessionSettings
    ask: Ask
    ask_food: AskFood
    tell: Tell
    note: Note

    async def attempt(
        self,
        number: int,
        timestep: int,
        food: str,
        action: str,
        extras: Mapping[str, str] | None = None,
    ) -> bool:
        """The timestep's attempts until one ends (not stopped); whether it got the bite.

        ``extras`` holds the answers of the modules after m2 (``{"m3": "small"}``):
        the command in the log carries them; the robot is sent the food and action.
        """
        for attempt in itertools.count(1):
            key = attempt_key(number, timestep, attempt)
            done = self.log.find(f"{key}/outcome")
            if done is not None:
                self._replay_confirm(done.data)
                return bool(done.data["succeeded"])
            outcome = await self._command(number, key, food, action, extras or {})
            if outcome is not None and outcome.status is AcquisitionStatus.CANCELED:
                food, action = await self._after_stop(number, timestep, key, food, action)
                continue
            return await self._outcome(number, timestep, key, food, outcome)
        raise AssertionError("unreachable")

    async def _command(
        self, number: int, key: str, food: str, action: str, extras: Mapping[str, str]
    ) -> AcquisitionOutcome | None:
        """Send the command and log the report; None if a crash lost the report of a sent one."""
        logged = self.log.find(f"{key}/robot")
        if logged is not None:
            status, detail = AcquisitionStatus(logged.data["code"]), logged.data["detail"]
            return AcquisitionOutcome(status, detail, logged.data.get("food_on_fork"))
        first = 1
        if self.log.find(key) is not None:
            # A resumed session: the arm may still move on a goal of the killed process.
            await self._settle_after_crash(key, food, action)
            tried, how = last_try(self.log, key)
            if how == "sent":
                # Sent, its report lost: the robot's word if it has one, else the person's.
                outcome = recalled(self.robot, food, action, key)
                if outcome is not None:
                    await self._log_outcome(key, outcome)
                return outcome
            if how == "refused":
                # Refused: nothing moved, no attempt. Its question again (a logged answer
                # is replayed), then the goal is sent again, as it would have been.
                error = self.log.find(f"{key}/refused-{tried}")
                assert error is not None
                await self._ask_after_refusal(key, tried, str(error.data["error"]))
            else:
                # Logged but never sent: no attempt happened. Marked so, and sent now.
                await self.log.append_async(
                    "robot_not_sent", {"command": key}, key=f"{key}/not-sent"
                )
            first = tried + 1
        else:
            command: dict[str, Any] = {
                "robot": self.robot.name,
                "food": food,
                "action": action,
                "bite": number,
            }
            if extras:
                command["extras"] = dict(extras)
            await self.log.append_async("robot_command", command, key=key)
        outcome = await self._acquire(key, food, action, first)
        await self._log_outcome(key, outcome)
        return outcome

    async def _log_outcome(self, key: str, outcome: AcquisitionOutcome) -> None:
        data: dict[str, Any] = {
            "status": outcome.status.name,
            "code": int(outcome.status),
            "detail": outcome.detail,
            "succeeded": outcome.succeeded,
        }
        if outcome.food_on_fork is not None:  # only a robot that reports: old logs keep their bytes
            data["food_on_fork"] = outcome.food_on_fork
        await self.log.append_async("robot_outcome", data, key=f"{key}/robot")

    async def _settle_after_crash(self, key: str, food: str, action: str) -> None:
        """Cancel every goal until the robot reports none, before anything is asked or sent."""
        # Every resumed process settles again: the one before may have sent the command anew.
        looks = await self._settled(f"{key}/resumed", key, food, action, tell=None)
        await self.log.append_async("robot_settled", {"command": key, "looks": looks})

    async def _settled(
        self,
        qid: str,
        key: str,
        food: str,
        action: str,
        gone: RobotUnreachable | None = None,
        tell: str | None = MAY_MOVE,
    ) -> int:
        """Settle the robot; while it stays out of reach, say so and ask (``q`` ends the meal).

        ``tell`` is said at once before each settle (the terminal shows no STOP screen);
        a robot on the page is settled with STOP on screen instead.
        """
        for look in itertools.count(1):
            if gone is None:
                try:
                    return await self._settle_once(key, food, action, tell)
                except RobotUnreachable as exc:
                    gone = exc
            where = f"{qid}/unreachable-{look}"
            data = {"command": key, "error": str(gone)}
            await self.log.append_async("robot_unreachable", data, key=f"{where}/gone")
            await self.ask(unreachable_question(where))
            gone = None
        raise AssertionError("unreachable")

    async def _settle_once(self, key: str, food: str, action: str, tell: str | None) -> int:
        robot = self.robot
        if isinstance(robot, Settles):  # the web page shows STOP meanwhile
            return await robot.settle(food, action, key)
        if tell is not None:
            await self.tell(tell)  # at once: a look may take seconds
        return await settle(robot)

    async def _after_stop(
        self, number: int, timestep: int, key: str, food: str, action: str
    ) -> tuple[str, str]:
        """A stopped motion: Resume keeps the food and action, Back lets the person choose."""
        reply = await self.ask(stopped_question(f"{key}/stopped", food, action))
        if reply.value == RESUME:
            return food, action
        decided = self.log.find(f"{question_id(number, timestep, 'm1')}/decision")
        plate = list(decided.data["plate"]) if decided is not None else []
        self.note(QueryType.LABEL)
        food = await self.ask_food(f"{key}/back/m1", food, plate)
        self.note(QueryType.ACTION)
        question = action_question(f"{key}/back/m2", food, action, self.catalog.actions)
        return food, (await self.ask(question)).value

    async def _outcome(
        self, number: int, timestep: int, key: str, food: str, outcome: AcquisitionOutcome | None
    ) -> bool:
        # Without the robot's word (a restart after the command), the person says.
        ask_person = self.settings.outcome == "person" or outcome is None
        if ask_person:
            self.note(QueryType.CONFIRM)
            question = confirm_question(question_id(number, timestep, "outcome"), food)
            got = (await self.ask(question)).value == "yes"
        else:
            assert outcome is not None
            got = outcome.succeeded
        await self.log.append_async(
            "outcome",
            {
                "bite": number,
                "timestep": timestep,
                "succeeded": got,
                "source": "person" if ask_person else "robot",
            },
            key=f"{key}/outcome",
        )
        await self.tell(outcome_words(got, food, where(self.log, number)))
        return got

    def _replay_confirm(self, data: Mapping[str, Any]) -> None:
        # A replayed step still counts its "Did I get it?" in the workload history.
        if data["source"] == "person":
            self.note(QueryType.CONFIRM)

    async def _acquire(
        self, key: str, food: str, action: str, first: int = 1
    ) -> AcquisitionOutcome:
        """The robot's report of one command; a dropped link is settled, then "Try again?".

        The command's tries are numbered from ``first`` (a resumed one goes on
        after the tries its log marks, :func:`last_try`).
        """
        plate = tuple(self._plate(key))
        for attempt in range(first, 1_000_000):
            sent = _SentMark(self.log, key, attempt)
            stops = stops_of(self.robot)
            try:
                return await self.robot.acquire(food, action, attempt=Attempt(key, sent, plate))
            except RobotRefused as exc:
                # No attempt: nothing moved. Said as the robot said it; sent again on "Try again".
                await self.log.append_async(
                    "robot_refused", {"error": str(exc)}, key=f"{key}/refused-{attempt}"
                )
                await self._ask_after_refusal(key, attempt, str(exc))
                continue
            except RobotDisconnected as exc:
                where = f"{key}/error-{attempt}"
                await self.log.append_async("error", {"error": str(exc)}, key=where)
                gone = exc if isinstance(exc, RobotUnreachable) else None
                if gone is not None or sent.done or await _maybe_busy(self.robot):
                    await self._settled(where, key, food, action, gone)
            if stops_of(self.robot) != stops:  # STOP while the robot was away: a stopped motion
                return AcquisitionOutcome(AcquisitionStatus.CANCELED, "STOP while out of reach")
            await self.ask(retry_question(f"{where}/retry", NOT_CONNECTED))
        raise AssertionError("unreachable")

    async def _ask_after_refusal(self, key: str, attempt: int, error: str) -> None:
        """The question after try ``attempt`` was refused: "The robot refused: …" (Try again)."""
        where = f"{key}/refused-{attempt}"
        await self.ask(retry_question(f"{where}/retry", f"The robot refused: {error}."))

    def _plate(self, key: str) -> list[str]:
        """The foods on the bite's plate, as its first m1 decision saw them (else none)."""
        decided = self.log.find(f"{key.split('/', 1)[0]}/t-1/m1/decision")
        plate = decided.data.get("plate") if decided is not None else None
        return [str(food) for food in plate] if isinstance(plate, list) else []


def where(log: SessionLog, number: int) -> str | None:
    """Where bite ``number``'s item lies (the robot went for it, whatever it is called)."""
    image = log.find(f"bite-{number}/image")
    return None if image is None else place_on_plate(image.data["plate"], image.data["target"])


def last_food(log: SessionLog, number: int) -> str | None:
    """The food the robot last went for in bite ``number`` (None before any attempt)."""
    foods = [e.data["food"] for e in log.events("robot_command") if e.data["bite"] == number]
    return foods[-1] if foods else None


def sent_key(key: str, attempt: int) -> str:
    """The key of ``robot_sent`` for try ``attempt`` of command ``key`` (the first: plain).

    >>> sent_key("bite-1/t-1/robot", 1), sent_key("bite-1/t-1/robot", 2)
    ('bite-1/t-1/robot/sent', 'bite-1/t-1/robot/sent-2')
    """
    return f"{key}/sent" if attempt == 1 else f"{key}/sent-{attempt}"


def last_try(log: SessionLog, key: str) -> tuple[int, str]:
    """The last try of command ``key`` its log marks, and how it ended: (number, how).

    A try is one ``acquire`` of the command (a refused goal or a dropped link
    is followed by another). ``how`` is "refused" (``robot_refused``: nothing
    moved, even if the goal was marked sent first, as over rosbridge), "sent"
    (``robot_sent`` and no refusal: the arm may have moved) or "not sent" (a
    dropped link before the goal went out, or no try marked at all: number 0).
    """
    tried = 0
    for attempt in itertools.count(1):
        marks = (sent_key(key, attempt), f"{key}/refused-{attempt}", f"{key}/error-{attempt}")
        if all(log.find(mark) is None for mark in marks):
            break
        tried = attempt
    if tried and log.find(f"{key}/refused-{tried}") is not None:
        return tried, "refused"
    if tried and log.find(sent_key(key, tried)) is not None:
        return tried, "sent"
    return tried, "not sent"


class _SentMark:
    """A try's ``sent``: logs ``robot_sent`` once, when the robot says the goal went out.

    The robot calls it synchronously, on the event loop, so it hands the event
    to the log's commit thread without waiting (``append_later``): the commit
    comes before the try's next event (its outcome, a refusal, an error),
    and if it fails that next event fails saying so. A crash before it is on
    disk is a crash just before it was marked, as it always could be: the
    resumed session settles the robot first, then sends the command again.
    """

    def __init__(self, log: SessionLog, key: str, attempt: int = 1) -> None:
        self.log, self.key, self.attempt, self.done = log, key, attempt, False

    def __call__(self) -> None:
        if not self.done:
            self.done = True
            mark = sent_key(self.key, self.attempt)
            self.log.append_later("robot_sent", {"command": self.key}, key=mark)


async def _maybe_busy(robot: Robot) -> bool:
    """Whether the robot may have a goal active; one that cannot say is taken as busy."""
    try:
        return (await robot.status()).busy
    except RobotDisconnected:
        return True
