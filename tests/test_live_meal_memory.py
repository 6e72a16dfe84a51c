"""What this meal teaches, live (issue 18): the food history read from the session's log.

The dish "tiny" (banana, strawberry) is eaten with the scripted robot and
front. m1 always asks and the person names *both* bites "banana": the robot
then believes it is at the same food twice (a dish file cannot hold two
bananas, a person's label can). What the meal taught is the food the robot
believed, never the plate's truth.
"""

from __future__ import annotations

import asyncio
from pathlib import Path

from biteask.live.history import FOOD_FAILED_REASON, food_answer, item_history, meal_steps
from biteask.live.log import SessionLog
from biteask.live.session_data import SessionSettings
from biteask.live.session_setup import SessionSources, open_session
from biteask.robot.base import AcquisitionStatus
from biteask.spec import M1, M2
from live_testkit import TINY
from test_live_session_stop import ScriptedFront, ScriptedRobot


def _meal(
    tmp_path: Path, replies: list[str], rule_m2: str, memory: bool, robot: ScriptedRobot
) -> ScriptedFront:
    tmp_path.mkdir(parents=True, exist_ok=True)
    dishes = tmp_path / "tiny.toml"
    dishes.write_text(TINY, encoding="utf-8")
    settings = SessionSettings(rule_m1="always", rule_m2=rule_m2, max_timesteps=2, memory=memory)
    front = ScriptedFront(replies)
    session = open_session(
        tmp_path / "meal.db", front, SessionSources(dishes=str(dishes)), settings
    )
    session.robot = robot
    assert asyncio.run(session.run()) == "finished"
    return front


def test_with_memory_a_food_that_failed_earlier_is_asked_about_and_says_why(
    tmp_path: Path,
) -> None:
    # Bite 1: "banana"; m2 (baseline) acts; the robot misses, then gets it. Bite 2:
    # the person says "banana" again. Without memory m2 acts alone at bite 2.
    plain_robot = ScriptedRobot([AcquisitionStatus.MOTION_FAILED])
    plain = _meal(
        tmp_path / "plain", ["banana", "banana", "banana"], "baseline", False, plain_robot
    )
    assert [q.id for q in plain.asked] == ["bite-1/t-1/m1", "bite-1/t-2/m1", "bite-2/t-1/m1"]
    # With memory: bite 1's retry is not asked (the answer is remembered); the banana
    # failed at bite 1, so at bite 2 m2 asks too, and says why.
    robot = ScriptedRobot([AcquisitionStatus.MOTION_FAILED])
    front = _meal(tmp_path / "kept", ["banana", "banana", "skewer"], "baseline", True, robot)
    assert [q.id for q in front.asked] == ["bite-1/t-1/m1", "bite-2/t-1/m1", "bite-2/t-1/m2"]
    assert front.asked[-1].text.startswith(f"{FOOD_FAILED_REASON} Should I ")
    assert robot.commands[-1] == ("banana", "skewer")
    with SessionLog.open(tmp_path / "kept" / "meal.db") as log:
        decision = log.find("bite-2/t-1/m2/decision")
        assert decision is not None and decision.data["quantities"]["food_failed"] == 1.0
        # The log's history: bite 1 failed once at the banana (t 1), then got it.
        steps = meal_steps(log, 2)
        assert [(s.bite, s.timestep, s.food, s.failed) for s in steps] == [
            (1, 1, "banana", True),
            (1, 2, "banana", False),
        ]
        seen = item_history(log, 2, 1, M2, "banana")
        assert (seen.food_failures, seen.food_asked) == (1, False)
        # m1 asked about the banana at bite 1; the strawberry has no history.
        assert item_history(log, 2, 1, M1, "banana").food_asked is True
        assert item_history(log, 2, 1, M1, "strawberry").food_failures == 0


def test_with_memory_the_persons_action_for_the_food_is_used_at_the_next_bite(
    tmp_path: Path,
) -> None:
    # m2 always asks. Bite 1: banana, scoop, got. Bite 2: "banana" again.
    plain = _meal(
        tmp_path / "plain",
        ["banana", "scoop", "banana", "scoop"],
        "always",
        False,
        ScriptedRobot([]),
    )
    assert len(plain.asked) == 4
    # With memory, bite 2's m2 is not asked: the person said "scoop" for the banana.
    robot = ScriptedRobot([])
    front = _meal(tmp_path / "kept", ["banana", "scoop", "banana"], "always", True, robot)
    assert [q.id for q in front.asked] == ["bite-1/t-1/m1", "bite-1/t-1/m2", "bite-2/t-1/m1"]
    assert robot.commands == [("banana", "scoop"), ("banana", "scoop")]
    with SessionLog.open(tmp_path / "kept" / "meal.db") as log:
        decision = log.find("bite-2/t-1/m2/decision")
        assert decision is not None and decision.data["remembered"] is True
        assert food_answer(log, 2, M2, "banana") == "scoop"
        assert food_answer(log, 2, M2, "strawberry") is None
