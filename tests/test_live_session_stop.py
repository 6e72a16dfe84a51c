"""A stopped motion (STOP, a lost page) asks Resume or Back; the person can set the meal's pace.

The dish "tiny" has two items, banana and strawberry, one bite each; the
rules are "always", so every timestep asks the food (m1) and the action (m2)
before the robot moves, and the robot's report says whether the bite was got.
"""

from __future__ import annotations

import asyncio
from collections.abc import Iterator
from pathlib import Path

import pytest

from biteask.live.log import SessionLog
from biteask.live.questions import Question, QuestionKind, Reply
from biteask.live.session import Session
from biteask.live.session_data import SessionSettings
from biteask.live.session_setup import SessionSources, open_session
from biteask.robot.base import AcquisitionOutcome, AcquisitionStatus, Attempt, RobotStatus


class Crash(Exception):
    """The front end's process died (the replies ran out)."""


class ScriptedFront:
    """Answers from a list; when it runs out, the process "dies" (raises :class:`Crash`)."""

    def __init__(self, replies: list[str]) -> None:
        self.replies: Iterator[str] = iter(replies)
        self.asked: list[Question] = []

    async def ask(self, question: Question) -> Reply:
        self.asked.append(question)
        value = next(self.replies, None)
        if value is None:
            raise Crash(question.id)
        return Reply(value, 0.0, "script")

    async def tell(self, message: str) -> None:
        pass


class ScriptedRobot:
    """A robot whose attempts end as ``statuses`` says, in order (then SUCCESS)."""

    name = "scripted"

    def __init__(self, statuses: list[AcquisitionStatus]) -> None:
        self.statuses = iter(statuses)
        self.commands: list[tuple[str, str]] = []

    async def acquire(
        self,
        food: str,
        action: str,
        item_id: str | None = None,
        *,
        attempt: Attempt | None = None,
    ) -> AcquisitionOutcome:
        self.commands.append((food, action))
        if attempt is not None:
            attempt.sent()
        return AcquisitionOutcome(next(self.statuses, AcquisitionStatus.SUCCESS), "scripted")

    async def cancel(self) -> None:
        pass

    async def status(self) -> RobotStatus:
        return RobotStatus(connected=True, busy=False)


def _session(
    db: Path,
    tiny: Path,
    front: ScriptedFront,
    *,
    pace: bool = False,
    resume: bool = False,
    tries: int = 5,
) -> Session:
    settings = SessionSettings(
        rule_m1="always", rule_m2="always", confirm_next=pace, max_timesteps=tries
    )
    return open_session(db, front, SessionSources(dishes=str(tiny)), settings, resume=resume)


def _ids(front: ScriptedFront) -> list[str]:
    return [q.id for q in front.asked]


def test_resume_sends_the_same_food_and_action_again(tmp_path: Path, tiny: Path) -> None:
    front = ScriptedFront(["banana", "scoop", "resume", "strawberry", "skewer"])
    session = _session(tmp_path / "meal.db", tiny, front)
    robot = ScriptedRobot([AcquisitionStatus.CANCELED])
    session.robot = robot
    assert asyncio.run(session.run()) == "finished"
    # Bite 1: the first attempt is stopped, Resume sends it again, it succeeds.
    assert robot.commands == [("banana", "scoop"), ("banana", "scoop"), ("strawberry", "skewer")]
    assert _ids(front) == [
        "bite-1/t-1/m1",
        "bite-1/t-1/m2",
        "bite-1/t-1/robot/stopped",
        "bite-2/t-1/m1",
        "bite-2/t-1/m2",
    ]
    assert front.asked[2].kind is QuestionKind.STOPPED
    assert front.asked[2].text == "Stopped. The robot is not moving."
    with SessionLog.open(tmp_path / "meal.db") as log:
        assert log.find("bite-1/t-1/robot/robot").data["status"] == "CANCELED"  # type: ignore[union-attr]
        assert log.find("bite-1/t-1/robot/outcome") is None  # a stop is not a miss
        assert log.find("bite-1/t-1/robot-2/outcome").data["succeeded"] is True  # type: ignore[union-attr]
        assert log.find("bite-1/t-2/m1") is None  # the stopped attempt used no timestep


def test_back_lets_the_person_choose_the_food_and_the_action(tmp_path: Path, tiny: Path) -> None:
    front = ScriptedFront(
        ["banana", "scoop", "back", "strawberry", "skewer", "strawberry", "skewer"]
    )
    session = _session(tmp_path / "meal.db", tiny, front)
    robot = ScriptedRobot([AcquisitionStatus.CANCELED])
    session.robot = robot
    assert asyncio.run(session.run()) == "finished"
    assert robot.commands[:2] == [("banana", "scoop"), ("strawberry", "skewer")]
    assert _ids(front)[2:5] == [
        "bite-1/t-1/robot/stopped",
        "bite-1/t-1/robot/back/m1",
        "bite-1/t-1/robot/back/m2",
    ]
    back_food, back_action = front.asked[3], front.asked[4]
    # Back asks the food with the robot's last food first, then the action.
    assert back_food.text == "Is this the banana?"
    assert back_action.text == "Should I scoop, skewer or twirl the strawberry?"


def test_a_restart_at_the_stop_question_asks_it_again(tmp_path: Path, tiny: Path) -> None:
    db = tmp_path / "meal.db"
    first = ScriptedFront(["banana", "scoop"])
    session = _session(db, tiny, first)
    session.robot = ScriptedRobot([AcquisitionStatus.CANCELED])
    with pytest.raises(Crash, match="bite-1/t-1/robot/stopped"):
        asyncio.run(session.run())
    session.log.close()
    second = ScriptedFront(["resume", "strawberry", "skewer"])
    again = _session(db, tiny, second, resume=True)
    robot = ScriptedRobot([])
    again.robot = robot
    assert asyncio.run(again.run()) == "finished"
    # The answers before the stop come from the log; the stop question is the first asked.
    assert _ids(second)[0] == "bite-1/t-1/robot/stopped"
    assert robot.commands == [("banana", "scoop"), ("strawberry", "skewer")]


def test_the_person_sets_the_pace_between_bites_and_before_a_retry(
    tmp_path: Path, tiny: Path
) -> None:
    front = ScriptedFront(
        ["banana", "scoop", "continue", "banana", "scoop", "continue", "strawberry", "skewer"]
    )
    session = _session(tmp_path / "meal.db", tiny, front, pace=True)
    # Bite 1 misses once, then gets it; bite 2 gets it at once.
    session.robot = ScriptedRobot([AcquisitionStatus.MOTION_FAILED])
    assert asyncio.run(session.run()) == "finished"
    paced = [(q.id, q.text) for q in front.asked if q.kind is QuestionKind.CONTINUE]
    # After the last bite nothing is asked: the meal is over.
    assert paced == [
        ("bite-1/t-1/continue", "Ready for me to try again?"),
        ("bite-1/continue", "Ready for the next bite?"),
    ]


def test_after_giving_up_the_person_says_when_the_next_bite_comes(
    tmp_path: Path, tiny: Path
) -> None:
    # T = 2: bite 1 misses twice and is given up; "skip" at its pace question only goes on.
    replies = ["banana", "scoop", "continue", "banana", "scoop", "skip", "strawberry", "skewer"]
    front = ScriptedFront(replies)
    session = _session(tmp_path / "meal.db", tiny, front, pace=True, tries=2)
    session.robot = ScriptedRobot([AcquisitionStatus.MOTION_FAILED] * 2)
    assert asyncio.run(session.run()) == "finished"
    paced = [(q.id, q.text) for q in front.asked if q.kind is QuestionKind.CONTINUE]
    assert paced == [
        ("bite-1/t-1/continue", "Ready for me to try again?"),
        ("bite-1/continue", "Ready for the next bite?"),
    ]
    with SessionLog.open(tmp_path / "meal.db") as log:
        assert log.find("bite-1/give-up") is not None
        assert log.find("bite-2/t-1/robot/outcome").data["succeeded"] is True  # type: ignore[union-attr]


def test_without_pace_nothing_extra_is_asked(tmp_path: Path, tiny: Path) -> None:
    front = ScriptedFront(["banana", "scoop", "strawberry", "skewer"])
    session = _session(tmp_path / "meal.db", tiny, front)
    session.robot = ScriptedRobot([])
    assert asyncio.run(session.run()) == "finished"
    assert [q.kind for q in front.asked].count(QuestionKind.CONTINUE) == 0
