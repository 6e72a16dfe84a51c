"""A session resumed after a crash during a robot command: it cancels first, then asks; a
command logged but never sent is marked so and is no attempt.

The dish "tiny" (banana, strawberry), rules "always" (two questions a bite), the robot's
outcome reported by the robot. The first process "dies" inside the robot's ``acquire``,
before or after the goal went out; the second resumes from the log.
"""

from __future__ import annotations

import asyncio
from pathlib import Path

import pytest

from biteask.live.log import SessionLog
from biteask.live.questions import Question, Reply
from biteask.robot.base import AcquisitionOutcome, AcquisitionStatus, Attempt, RobotStatus
from biteask.robot.simulated import SimulatedRobot, SuccessModel, attempt_draw
from test_live_session_stop import Crash, ScriptedFront, _session


class Journal:
    """What happened, in order, across the robot and the front end of one process."""

    def __init__(self) -> None:
        self.entries: list[str] = []


class JournalRobot:
    """Notes each cancel and command; ``die`` = "before" or "after" the goal goes out."""

    name = "journal"

    def __init__(self, journal: Journal, die: str | None = None) -> None:
        self.journal, self.die = journal, die

    async def acquire(
        self,
        food: str,
        action: str,
        item_id: str | None = None,
        *,
        attempt: Attempt | None = None,
    ) -> AcquisitionOutcome:
        if self.die == "before":
            raise Crash("before the goal went out")
        if attempt is not None:
            attempt.sent()
        self.journal.entries.append(f"goal {food} {action}")
        if self.die == "after":
            raise Crash("while the arm moved")
        return AcquisitionOutcome(AcquisitionStatus.SUCCESS, "journal")

    async def cancel(self) -> None:
        self.journal.entries.append("cancel")

    async def status(self) -> RobotStatus:
        return RobotStatus(connected=True, busy=False)


class JournalFront(ScriptedFront):
    def __init__(self, replies: list[str], journal: Journal) -> None:
        super().__init__(replies)
        self.journal = journal

    async def ask(self, question: Question) -> Reply:
        self.journal.entries.append(f"ask {question.id}")
        return await super().ask(question)


def _crash_then_resume(tmp_path: Path, tiny: Path, die: str, replies: list[str]) -> Journal:
    db = tmp_path / "meal.db"
    first = _session(db, tiny, ScriptedFront(["banana", "scoop"]))
    first.robot = JournalRobot(Journal(), die=die)
    with pytest.raises(Crash):
        asyncio.run(first.run())
    first.log.close()
    journal = Journal()
    again = _session(db, tiny, JournalFront(replies, journal), resume=True)
    again.robot = JournalRobot(journal)
    assert asyncio.run(again.run()) == "finished"
    again.log.close()
    return journal


def test_a_command_sent_before_the_crash_is_cancelled_first_then_asked(
    tmp_path: Path, tiny: Path
) -> None:
    journal = _crash_then_resume(tmp_path, tiny, "after", ["yes", "strawberry", "skewer"])
    # The arm may still move on the killed process's goal: cancel before any question.
    assert journal.entries[:2] == ["cancel", "ask bite-1/t-1/outcome"]
    assert journal.entries.count("goal banana scoop") == 0  # not sent again
    with SessionLog.open(tmp_path / "meal.db") as log:
        settled = log.events("robot_settled")
        assert [e.data for e in settled] == [{"command": "bite-1/t-1/robot", "looks": 1}]
        outcome = log.find("bite-1/t-1/robot/outcome")
        assert outcome is not None and outcome.data["source"] == "person"


def test_a_command_logged_but_never_sent_is_marked_and_not_asked_about(
    tmp_path: Path, tiny: Path
) -> None:
    journal = _crash_then_resume(tmp_path, tiny, "before", ["strawberry", "skewer"])
    # No "Did I get it?" about a goal that never went out: it is sent now, after a cancel.
    assert journal.entries[:2] == ["cancel", "goal banana scoop"]
    assert not any(entry.endswith("/outcome") for entry in journal.entries)
    with SessionLog.open(tmp_path / "meal.db") as log:
        assert log.find("bite-1/t-1/robot/not-sent") is not None
        outcome = log.find("bite-1/t-1/robot/outcome")
        assert outcome is not None and outcome.data["source"] == "robot"
        assert [e.key for e in log.events("robot_sent")][:1] == ["bite-1/t-1/robot/sent"]


def test_the_simulated_robot_recalls_the_attempt_a_crash_cut_off(
    tmp_path: Path, tiny: Path
) -> None:
    db = tmp_path / "meal.db"
    # One try a bite: bite 1 is not tried again whatever the outcome, so the answers are known.
    first = _session(db, tiny, ScriptedFront(["banana", "scoop"]), tries=1)
    first.robot = JournalRobot(Journal(), die="after")
    with pytest.raises(Crash):
        asyncio.run(first.run())
    first.log.close()
    front = ScriptedFront(["strawberry", "skewer"])
    again = _session(db, tiny, front, resume=True)
    again.robot = SimulatedRobot(seed=again.settings.seed)
    assert asyncio.run(again.run()) == "finished"
    again.log.close()
    # Its draw is the attempt's own: the same outcome the killed process would have had.
    assert "bite-1/t-1/outcome" not in [q.id for q in front.asked]
    with SessionLog.open(db) as log:
        report = log.find("bite-1/t-1/robot/robot")
        outcome = log.find("bite-1/t-1/robot/outcome")
    assert report is not None and "recalled after a restart" in report.data["detail"]
    drawn = attempt_draw(again.settings.seed, "bite-1/t-1/robot") < SuccessModel().probability(
        "banana", "scoop"
    )
    assert outcome is not None and outcome.data == {**outcome.data, "succeeded": drawn}
    assert outcome.data["source"] == "robot"
