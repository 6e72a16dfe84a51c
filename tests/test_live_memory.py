"""Memory in live sessions (``--memory``): a question the person answered is not asked again.

The dish "tiny" has two items, banana and strawberry, one bite each; the
rules are "always", so without memory every timestep asks the food (m1) and
the action (m2). The scripted robot misses bite 1's first attempt, so bite 1
has a second timestep on the same plate image: the same two questions again.
"""

from __future__ import annotations

import asyncio
import sqlite3
from pathlib import Path

import pytest

from biteask.errors import BiteaskInputError
from biteask.live.log import SessionLog
from biteask.live.memory import LiveMemory, Recall
from biteask.live.session import Session
from biteask.live.session_data import SessionSettings
from biteask.live.session_setup import SessionSources, open_session
from biteask.robot.base import AcquisitionOutcome, AcquisitionStatus, Attempt
from test_live_session_stop import Crash, ScriptedFront, ScriptedRobot

MISS = AcquisitionStatus.MOTION_FAILED


def _session(
    db: Path, tiny: Path, front: ScriptedFront, *, memory: bool, resume: bool = False
) -> Session:
    settings = SessionSettings(rule_m1="always", rule_m2="always", memory=memory)
    return open_session(db, front, SessionSources(dishes=str(tiny)), settings, resume=resume)


def _ids(front: ScriptedFront) -> list[str]:
    return [q.id for q in front.asked]


def test_a_retry_after_a_miss_asks_again_without_memory(tmp_path: Path, tiny: Path) -> None:
    front = ScriptedFront(["banana", "scoop", "banana", "scoop", "strawberry", "skewer"])
    session = _session(tmp_path / "meal.db", tiny, front, memory=False)
    session.robot = ScriptedRobot([MISS])
    assert asyncio.run(session.run()) == "finished"
    assert _ids(front) == [
        "bite-1/t-1/m1",
        "bite-1/t-1/m2",
        "bite-1/t-2/m1",  # the same image, the same questions: asked again
        "bite-1/t-2/m2",
        "bite-2/t-1/m1",
        "bite-2/t-1/m2",
    ]
    decision = session.log.find("bite-1/t-2/m1/decision")
    assert decision is not None and "remembered" not in decision.data
    assert session.log.events("remember") == []  # no memory, nothing of it in the log
    session.log.close()


def test_a_retry_after_a_miss_asks_nothing_with_memory(tmp_path: Path, tiny: Path) -> None:
    front = ScriptedFront(["banana", "scoop", "strawberry", "skewer"])
    session = _session(tmp_path / "meal.db", tiny, front, memory=True)
    robot = ScriptedRobot([MISS])
    session.robot = robot
    assert asyncio.run(session.run()) == "finished"
    # Bite 1's second timestep: the food and the action are remembered, nothing is asked.
    assert _ids(front) == ["bite-1/t-1/m1", "bite-1/t-1/m2", "bite-2/t-1/m1", "bite-2/t-1/m2"]
    assert robot.commands == [("banana", "scoop"), ("banana", "scoop"), ("strawberry", "skewer")]
    log = session.log
    for module, answer in (("m1", "banana"), ("m2", "scoop")):
        decision = log.find(f"bite-1/t-2/{module}/decision")
        assert decision is not None
        assert decision.data["remembered"] is True
        assert decision.data["queried"] is False
        assert decision.data["answer"] == answer
        assert log.find(f"bite-1/t-2/{module}") is None  # no question event
    # Bite 2 is another image: its questions are new, and asked.
    assert "remembered" not in log.find("bite-2/t-1/m1/decision").data  # type: ignore[union-attr]
    remembered = [(e.key, e.data["answer"]) for e in log.events("remember")]
    assert remembered == [
        ("bite-1/t-1/m1/remember", "banana"),
        ("bite-1/t-1/m2/remember", "scoop"),
        ("bite-2/t-1/m1/remember", "strawberry"),
        ("bite-2/t-1/m2/remember", "skewer"),
    ]
    # The m2 question is about the food m1 settled: its upstream is kept.
    assert log.find("bite-1/t-1/m2/remember").data["upstream"] == "banana"  # type: ignore[union-attr]
    # Only this meal's two questions count against the person's workload per bite.
    assert log.find("end").data["questions"] == 4  # type: ignore[union-attr]
    log.close()


class CrashOnce(ScriptedRobot):
    """A robot whose first attempt crashes the process before its outcome is logged."""

    def __init__(self) -> None:
        super().__init__([MISS])
        self.crashed = False

    async def acquire(
        self,
        food: str,
        action: str,
        item_id: str | None = None,
        *,
        attempt: Attempt | None = None,
    ) -> AcquisitionOutcome:
        if not self.crashed:
            self.crashed = True
            if attempt is not None:
                attempt.sent()  # the goal went out, then the process died
            raise Crash("robot")
        return await super().acquire(food, action, item_id, attempt=attempt)


def test_a_resumed_session_rebuilds_its_memory_from_the_log(tmp_path: Path, tiny: Path) -> None:
    db = tmp_path / "meal.db"
    first = ScriptedFront(["banana", "scoop"])
    session = _session(db, tiny, first, memory=True)
    session.robot = CrashOnce()
    with pytest.raises(Crash):
        asyncio.run(session.run())
    session.log.close()
    # The new process knows bite 1's answers only from the log's remember events.
    second = ScriptedFront(["no", "strawberry", "skewer"])
    again = _session(db, tiny, second, memory=True, resume=True)
    again.robot = ScriptedRobot([])
    assert asyncio.run(again.run()) == "finished"
    asked = _ids(second)
    assert "bite-1/t-2/m1" not in asked and "bite-1/t-2/m2" not in asked
    decision = again.log.find("bite-1/t-2/m1/decision")
    assert decision is not None and decision.data["remembered"] is True
    again.log.close()


def test_without_the_exact_image_the_dish_and_position_answer() -> None:
    memory = LiveMemory()
    plate = Recall("m1", "aa" * 32, "tiny", "banana,kiwi", 0, None)
    memory.note({**plate.as_dict(), "answer": "banana"}, at=1.0)
    # Another photo of the same plate (another hash), the same item position: remembered.
    assert memory.recall(Recall("m1", "bb" * 32, "tiny", "banana,kiwi", 0, None)) == "banana"
    # Another item position, another module, another upstream food: not this question.
    assert memory.recall(Recall("m1", "bb" * 32, "tiny", "banana,kiwi", 1, None)) is None
    assert memory.recall(Recall("m2", "aa" * 32, "tiny", "banana,kiwi", 0, "banana")) is None
    # Another plate of the dish (kiwi left, at index 0): position 0 is another item there.
    assert memory.recall(Recall("m1", "bb" * 32, "tiny", "kiwi", 0, None)) is None
    # A frame with no position (a folder image, a camera) is found by its exact hash only.
    assert memory.recall(Recall("m1", "aa" * 32, None, None, None, None)) == "banana"
    assert memory.recall(Recall("m1", "cc" * 32, None, None, None, None)) is None


def test_the_exact_image_comes_before_the_position() -> None:
    memory = LiveMemory()
    memory.note(
        {**Recall("m1", "aa" * 32, "tiny", "banana,kiwi", 0, None).as_dict(), "answer": "kiwi"}, 1.0
    )
    memory.note(
        {**Recall("m1", "bb" * 32, "tiny", "banana,kiwi", 0, None).as_dict(), "answer": "banana"},
        2.0,
    )
    # Image aa at position 0: its own answer (kiwi), not the position's latest (banana).
    assert memory.recall(Recall("m1", "aa" * 32, "tiny", "banana,kiwi", 0, None)) == "kiwi"


def test_a_log_of_old_settings_opens_without_memory(tmp_path: Path, tiny: Path) -> None:
    front = ScriptedFront(["banana", "scoop", "strawberry", "skewer"])
    session = _session(tmp_path / "meal.db", tiny, front, memory=False)
    assert session.memory is None
    session.log.close()
    with SessionLog.open(tmp_path / "meal.db") as log:
        assert log.meta["settings"]["memory"] is False


# ----------------------------------------------------- across meals ---


def _meal_with_file(db: Path, tiny: Path, file: Path, replies: list[str]) -> ScriptedFront:
    front = ScriptedFront(replies)
    settings = SessionSettings(rule_m1="always", rule_m2="always", memory_file=str(file))
    session = open_session(db, front, SessionSources(dishes=str(tiny)), settings)
    session.robot = ScriptedRobot([])
    assert asyncio.run(session.run()) == "finished"
    session.log.close()
    return front


def test_a_second_meal_on_the_same_dish_asks_fewer_questions(tmp_path: Path, tiny: Path) -> None:
    file = tmp_path / "answers.db"
    first = _meal_with_file(
        tmp_path / "one.db", tiny, file, ["banana", "scoop", "strawberry", "skewer"]
    )
    assert len(first.asked) == 4  # a new file knows nothing: both bites ask food and action
    rows = sqlite3.connect(file).execute(
        "SELECT sha256 IS NOT NULL, dish, position, module, upstream, answer FROM answers"
    )
    assert sorted(rows) == [
        (1, "tiny", 0, "m1", None, "banana"),
        (1, "tiny", 0, "m1", None, "strawberry"),
        (1, "tiny", 0, "m2", "banana", "scoop"),
        (1, "tiny", 0, "m2", "strawberry", "skewer"),
    ]
    # The same dish the next day: the same plate images, every answer known. Nothing is asked.
    second = _meal_with_file(tmp_path / "two.db", tiny, file, [])
    assert second.asked == []
    with SessionLog.open(tmp_path / "two.db") as log:
        decisions = log.events("decision")
        assert [d.data["answer"] for d in decisions] == ["banana", "scoop", "strawberry", "skewer"]
        assert all(d.data["remembered"] and not d.data["queried"] for d in decisions)


def test_resuming_appends_no_answer_twice(tmp_path: Path, tiny: Path) -> None:
    file = tmp_path / "answers.db"
    db = tmp_path / "meal.db"
    settings = SessionSettings(rule_m1="always", rule_m2="always", memory_file=str(file))
    session = open_session(
        db, ScriptedFront(["banana", "scoop"]), SessionSources(dishes=str(tiny)), settings
    )
    session.robot = ScriptedRobot([])
    with pytest.raises(Crash):
        asyncio.run(session.run())
    session.log.close()
    again = open_session(db, ScriptedFront(["strawberry", "skewer"]), resume=True)
    again.robot = ScriptedRobot([])
    assert asyncio.run(again.run()) == "finished"
    again.log.close()
    # Bite 1's two answers came back from the log on the resumed walk: still one row each.
    count = sqlite3.connect(file).execute("SELECT COUNT(*) FROM answers").fetchone()
    assert count == (4,)


def test_a_file_that_is_no_memory_file_is_a_clear_error(tmp_path: Path, tiny: Path) -> None:
    file = tmp_path / "answers.db"
    file.write_text("not a database, just words" * 10, encoding="utf-8")
    settings = SessionSettings(memory_file=str(file))
    with pytest.raises(BiteaskInputError, match=r"--memory-file.*is not a memory file"):
        open_session(
            tmp_path / "meal.db", ScriptedFront([]), SessionSources(dishes=str(tiny)), settings
        )
    assert not (tmp_path / "meal.db").exists()  # checked before the log is made
