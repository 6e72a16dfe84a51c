"""A session resumed after a crash right after the robot refused a goal (issue 24).

A refused goal (``robot_refused``) never moved the arm and is no attempt: the
resumed session asks the refusal's own retry question ("The robot refused: …
Try again?"), never "Did I get it?". Like ada_feeding over rosbridge, the
robot below marks the goal sent before it refuses it. The dish "tiny"
(banana, strawberry), rules "always", the robot's outcome reported by the
robot; the first process "dies" (raises :class:`Crash`) at the place named.
"""

from __future__ import annotations

import asyncio
from pathlib import Path

import pytest

from biteask.live import robot_steps
from biteask.live.log import SessionLog
from biteask.live.questions import Question
from biteask.robot.base import (
    AcquisitionOutcome,
    AcquisitionStatus,
    Attempt,
    RobotRefused,
    RobotStatus,
)
from test_live_session_crash_robot import Journal, JournalFront
from test_live_session_stop import Crash, ScriptedFront, _session

REFUSAL = "AcquireFood: Action goal was rejected"
RETRY = "bite-1/t-1/robot/refused-1/retry"


class RefusingRobot:
    """Marks each goal sent; refuses the first ``refusals``; ``die`` while the next one moves."""

    name = "refusing"

    def __init__(self, journal: Journal, refusals: int = 0, die: bool = False) -> None:
        self.journal, self.refusals, self.die = journal, refusals, die

    async def acquire(
        self,
        food: str,
        action: str,
        item_id: str | None = None,
        *,
        attempt: Attempt | None = None,
    ) -> AcquisitionOutcome:
        if attempt is not None:
            attempt.sent()  # rosbridge: the goal is out before the server's answer comes
        self.journal.entries.append(f"goal {food} {action}")
        if self.refusals > 0:
            self.refusals -= 1
            raise RobotRefused(REFUSAL)
        if self.die:
            raise Crash("while the arm moved")
        return AcquisitionOutcome(AcquisitionStatus.SUCCESS, "refusing")

    async def cancel(self) -> None:
        self.journal.entries.append("cancel")

    async def status(self) -> RobotStatus:
        return RobotStatus(connected=True, busy=False)


def _first_process(tmp_path: Path, tiny: Path, replies: list[str], die: bool = False) -> Path:
    """Bite 1 (banana, scoop) refused once, then the process dies where ``replies`` run out."""
    db = tmp_path / "meal.db"
    first = _session(db, tiny, ScriptedFront(replies))
    first.robot = RefusingRobot(Journal(), refusals=1, die=die)
    with pytest.raises(Crash):
        asyncio.run(first.run())
    first.log.close()
    return db


def _resume(db: Path, tiny: Path, replies: list[str]) -> tuple[Journal, list[Question]]:
    """The meal resumed with ``replies``; what its robot and front saw (it must finish)."""
    journal = Journal()
    front = JournalFront(replies, journal)
    again = _session(db, tiny, front, resume=True)
    again.robot = RefusingRobot(journal)
    try:
        ended = asyncio.run(again.run())
    except Crash as crash:  # the replies ran out: a question the meal should not have asked
        ended = f"crashed at {crash}"
    finally:
        again.log.close()
    journal.entries.append(f"ended {ended}")
    return journal, front.asked


def _check_no_attempt_was_asked_about(db: Path, journal: Journal) -> None:
    assert "ask bite-1/t-1/outcome" not in journal.entries  # no "Did I get it?"
    assert journal.entries[-1] == "ended finished"
    with SessionLog.open(db) as log:
        outcome = log.find("bite-1/t-1/robot/outcome")
        assert outcome is not None and outcome.data["source"] == "robot"
        assert outcome.data["succeeded"] is True
        assert len(log.events("robot_refused")) == 1
        assert log.find("bite-1/t-2/m1") is None  # the refusal used no timestep


def test_a_crash_while_the_refusals_question_is_open_resumes_at_that_question(
    tmp_path: Path, tiny: Path
) -> None:
    db = _first_process(tmp_path, tiny, ["banana", "scoop"])
    journal, asked = _resume(db, tiny, ["retry", "strawberry", "skewer"])
    # The arm is settled first; then the refusal's question, said as the robot said it.
    assert journal.entries[:3] == ["cancel", f"ask {RETRY}", "goal banana scoop"]
    assert asked[0].text == f"The robot refused: {REFUSAL}. Nothing is lost. Try again?"
    _check_no_attempt_was_asked_about(db, journal)


def test_a_crash_before_the_refusals_question_is_shown_resumes_at_that_question(
    tmp_path: Path, tiny: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    def die(qid: str, problem: str) -> Question:
        raise Crash(f"before {qid} was asked")

    monkeypatch.setattr(robot_steps, "retry_question", die)
    db = _first_process(tmp_path, tiny, ["banana", "scoop"])
    monkeypatch.undo()
    with SessionLog.open(db) as log:
        assert log.find("bite-1/t-1/robot/refused-1") is not None
        assert log.find(RETRY) is None  # never shown
    journal, _ = _resume(db, tiny, ["retry", "strawberry", "skewer"])
    assert journal.entries[:3] == ["cancel", f"ask {RETRY}", "goal banana scoop"]
    _check_no_attempt_was_asked_about(db, journal)


def test_a_crash_after_try_again_before_the_goal_went_out_sends_it_again(
    tmp_path: Path, tiny: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.setattr(RefusingRobot, "acquire", _refuse_then_die)
    db = _first_process(tmp_path, tiny, ["banana", "scoop", "retry"])
    monkeypatch.undo()
    journal, _ = _resume(db, tiny, ["strawberry", "skewer"])
    # "Try again" was answered: it is not asked again, the goal is sent (once), not asked about.
    assert journal.entries[:2] == ["cancel", "goal banana scoop"]
    _check_no_attempt_was_asked_about(db, journal)


async def _refuse_then_die(
    self: RefusingRobot,
    food: str,
    action: str,
    item_id: str | None = None,
    *,
    attempt: Attempt | None = None,
) -> AcquisitionOutcome:
    """The first goal is refused; the second dies before it goes out."""
    if self.refusals == 0:
        raise Crash("before the goal went out again")
    self.refusals -= 1
    if attempt is not None:
        attempt.sent()
    raise RobotRefused(REFUSAL)


def test_a_crash_while_the_goal_sent_again_moves_asks_about_that_attempt(
    tmp_path: Path, tiny: Path
) -> None:
    db = _first_process(tmp_path, tiny, ["banana", "scoop", "retry"], die=True)
    with SessionLog.open(db) as log:
        sent = [e.key for e in log.events("robot_sent")]
    assert sent == ["bite-1/t-1/robot/sent", "bite-1/t-1/robot/sent-2"]  # each try's own mark
    journal, _ = _resume(db, tiny, ["yes", "strawberry", "skewer"])
    # The goal sent after "Try again" went out: that is an attempt, and the person is asked.
    assert journal.entries[:2] == ["cancel", "ask bite-1/t-1/outcome"]
    assert "goal banana scoop" not in journal.entries
    assert journal.entries[-1] == "ended finished"
