"""Pages of eight for "Which food is it?"; the export follows the pages and stopped attempts."""

from __future__ import annotations

import asyncio
from pathlib import Path

from biteask.foods import default_catalog
from biteask.live.export import _Session, _timestep_outcome, export_sessions
from biteask.live.log import Event
from biteask.live.questions import MORE_FOODS, food_pages, other_food_question
from biteask.live.session_data import SessionSettings
from biteask.live.session_setup import SessionSources, open_session
from live_testkit import TINY
from test_live_session_stop import ScriptedFront, ScriptedRobot


def test_the_built_in_foods_take_six_pages_and_the_last_goes_back_to_the_first() -> None:
    labels = default_catalog().labels
    # 45 foods, eight to a page: pages of 8, 8, 8, 8, 8 and 5.
    assert len(labels) == 45 and food_pages(labels) == 6
    first = other_food_question("q", labels, 1)
    last = other_food_question("q", labels, 6)
    assert [c.value for c in first.choices] == [*labels[:8], MORE_FOODS]
    assert first.choices[-1].text == "More foods (page 2 of 6)"
    assert [c.value for c in last.choices] == [*labels[40:], MORE_FOODS]
    assert last.choices[-1].text == "More foods (page 1 of 6)"


def test_a_food_on_the_second_page_is_the_one_the_robot_uses(tmp_path: Path) -> None:
    labels = default_catalog().labels
    ninth = labels[8]  # the first food of page 2
    dishes = tmp_path / "tiny.toml"
    dishes.write_text(TINY, encoding="utf-8")
    front = ScriptedFront(["other", MORE_FOODS, ninth, "scoop", "strawberry", "skewer"])
    settings = SessionSettings(rule_m1="always", rule_m2="always")
    db = tmp_path / "meal.db"
    session = open_session(db, front, SessionSources(dishes=str(dishes)), settings)
    robot = ScriptedRobot([])
    session.robot = robot
    assert asyncio.run(session.run()) == "finished"
    assert [q.id for q in front.asked[:4]] == [
        "bite-1/t-1/m1",
        "bite-1/t-1/m1/which",
        "bite-1/t-1/m1/which/page-2",
        "bite-1/t-1/m2",
    ]
    assert robot.commands[0] == (ninth, "scoop")
    session.log.close()
    export_sessions([db], tmp_path / "export")
    lines = (tmp_path / "export" / "labels.jsonl").read_text(encoding="utf-8").splitlines()
    # The pages' "more" is no label; the food picked on page 2 is.
    assert any(f'"answer": "{ninth}"' in line for line in lines)
    assert not any(f'"answer": "{MORE_FOODS}"' in line for line in lines)


def _event(key: str, data: dict[str, object]) -> Event:
    return Event(seq=1, kind="x", at=0.0, key=key, data=dict(data))


def test_a_timesteps_outcome_is_its_last_attempts() -> None:
    stopped_then_got = {
        "bite-1/t-1/robot": _event("bite-1/t-1/robot", {}),
        "bite-1/t-1/robot-2": _event("bite-1/t-1/robot-2", {}),
        "bite-1/t-1/robot-2/outcome": _event("o", {"succeeded": True}),
    }
    session = _Session("s", "s/meal", {}, stopped_then_got)
    assert _timestep_outcome(session, "bite-1/t-1") == {"succeeded": True}
    assert _timestep_outcome(session, "bite-1/t-2") is None  # never sent
