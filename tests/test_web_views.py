"""What the page's templates are given: the plate drawing, the icons, the researcher's rows.

The numbers are worked by hand in the comments, not recomputed with the module's helpers.
"""

from __future__ import annotations

from pathlib import Path

import pytest

pytest.importorskip("fastapi")

from biteask.live.log import SessionLog
from biteask.live.questions import action_question, label_question, other_food_question
from biteask.web.front import Screen
from biteask.web.views import plate_view, question_view, researcher_rows, screen_view


def _log(tmp_path: Path) -> SessionLog:
    return SessionLog.create(tmp_path / "meal.db", {"settings": {}, "sources": {}})


def test_a_plate_of_three_rings_its_target_and_names_where_it_is(tmp_path: Path) -> None:
    with _log(tmp_path) as log:
        log.append(
            "image",
            {"path": None, "plate": ["kiwi", "banana", "grape"], "target": "banana"},
            key="bite-1/image",
        )
        plate = plate_view(log, "meal-1", 1)
    assert plate is not None and plate.image_url is None
    # Three items round the plate (radius 28 about the centre 50, 50), the first at the top:
    # item 0 at 0°: (50, 22); item 1 at 120°: (50 + 28·sin 120°, 50 − 28·cos 120°) =
    # (50 + 24.25, 50 + 14) = (74.2, 64.0); item 2 at 240°: (25.8, 64.0). r = 12 for ≤ 4 items.
    assert [(i["cx"], i["cy"], i["r"], i["target"]) for i in plate.items] == [
        (50.0, 22.0, 12, False),
        (74.2, 64.0, 12, True),
        (25.8, 64.0, 12, False),
    ]
    # The target is item 1 of 3: eighths round the plate = round(8 · 1/3) = 3 → "bottom right".
    assert plate.where == "The robot means the ringed item, at the bottom right of the plate."
    assert plate.alt == "A drawing of the plate: 3 items, the ringed item, at the bottom right."


def test_a_photo_is_served_by_its_bite_and_no_plate_without_an_image(tmp_path: Path) -> None:
    with _log(tmp_path) as log:
        log.append("image", {"path": "plates/p1.jpg", "plate": None}, key="bite-2/image")
        photo = plate_view(log, "meal-1", 2)
        assert plate_view(log, "meal-1", 3) is None  # no image logged for bite 3
        assert plate_view(log, "meal-1", None) is None
    assert photo is not None and photo.image_url == "/s/meal-1/image/2" and photo.items == []


def test_icons_say_yes_for_the_guess_food_for_the_others_and_the_action_by_name() -> None:
    label = question_view(label_question("q", "kiwi", ["kiwi", "grape"]), None)
    assert [(c["number"], c["icon"]) for c in label["choices"]] == [
        (1, "yes"),
        (2, "food"),
        (3, "other"),
    ]
    which = question_view(other_food_question("q", ["kiwi", "grape"]), None)
    assert [c["icon"] for c in which["choices"]] == ["food", "food"]  # no guess here
    action = question_view(action_question("q", "kiwi", "scoop", ["skewer", "scoop"]), None)
    assert [c["icon"] for c in action["choices"]] == ["scoop", "skewer"]
    assert [(c["key"], c["value"]) for c in action["controls"]] == [
        ("s", "skip"),
        ("d", "done"),
        ("q", "stop"),
    ]


def test_the_screen_speaks_the_question_and_the_motion(tmp_path: Path) -> None:
    question = label_question("bite-1/t-1/m1", "kiwi", ["kiwi"])
    with _log(tmp_path) as log:
        asking = screen_view(Screen("question", 3, question=question, bite=1), log, "meal-1")
        moving = screen_view(Screen("motion", 4, motion=("kiwi", "skewer"), bite=1), log, "m")
        ended = screen_view(Screen("ended", 5, message="The plate is done."), log, "m")
    assert asking["speak"] == "Is this the kiwi?" and asking["question"] is not None
    assert moving["speak"] == "I am going to skewer the kiwi. Press STOP to stop."
    assert moving["question"] is None and moving["motion"] == {
        "food": "kiwi",
        "action": "skewer",
        "text": "I am going to skewer the kiwi.",
    }
    assert ended["ended"] == {"text": "The plate is done."} and ended["plate"] is None


def test_the_researcher_sees_each_decision_newest_first_with_the_persons_reply(
    tmp_path: Path,
) -> None:
    decision = {
        "bite": 1,
        "timestep": 1,
        "module": "m1",
        "rule": "rule_2",
        "epsilon": 0.4,
        "workload": 0.35,
        "queried": True,
        "answer": "kiwi",
        "confidences": [70.5, 65.0],
        "quantities": {"set_size": 2, "note": "text is not a quantity"},
    }
    with _log(tmp_path) as log:
        # Two trials; the first's bite is its second detection (picked 1): kiwi, then grape.
        answers = [
            {"outputs": [[["pear", 90.0]], [["kiwi", 70.5], ["grape", 20.0]]], "problem": None},
            {"outputs": [[["kiwi", 65.0]]], "problem": None},
        ]
        log.append("model", {"answers": answers}, key="bite-1/t-1/m1/model")
        log.append("decision", {**decision, "picked": [1, 0]}, key="bite-1/t-1/m1/decision")
        log.append("answer", {"value": "grape"}, key="bite-1/t-1/m1/answer")
        log.append("decision", {**decision, "module": "m2", "queried": False}, key="m2")
        rows = researcher_rows(log)
    assert [(r["module"], r["queried"], r["reply"]) for r in rows] == [
        ("m2", False, None),
        ("m1", True, "grape"),
    ]
    assert rows[1]["quantities"] == {"set_size": 2.0}
    assert rows[1]["confidences"] == [70.5, 65.0] and rows[1]["workload"] == 0.35
    assert rows[1]["candidates"] == [["kiwi", 70.5], ["grape", 20.0]]
    assert rows[0]["candidates"] == []  # m2's model answers are not in this log


def test_the_researcher_sees_the_food_chosen_after_something_else(tmp_path: Path) -> None:
    decision = {"bite": 1, "timestep": 1, "module": "m1", "rule": "always", "epsilon": None}
    decision |= {"workload": 0.2, "queried": True, "answer": "kiwi", "quantities": {}}
    with _log(tmp_path) as log:
        log.append("decision", decision, key="bite-1/t-1/m1/decision")
        log.append("answer", {"value": "other"}, key="bite-1/t-1/m1/answer")
        # Still choosing: nothing to show yet (not "other").
        assert researcher_rows(log)[0]["reply"] is None
        # Page 1 of "Which food is it?": "More foods"; page 2: pear.
        log.append("answer", {"value": "more"}, key="bite-1/t-1/m1/which/answer")
        log.append("answer", {"value": "pear"}, key="bite-1/t-1/m1/which/page-2/answer")
        assert researcher_rows(log)[0]["reply"] == "pear"


def test_each_text_is_said_once_and_nothing_but_questions_and_outcomes(tmp_path: Path) -> None:
    question = label_question("bite-2/t-1/m1", "kiwi", ["kiwi"])
    with _log(tmp_path) as log:
        ended = screen_view(Screen("ended", 9, message="The meal is done. Thank you!"), log, "m")
        working = screen_view(Screen("working", 2, message="I got the kiwi."), log, "m")
        asking = screen_view(
            Screen("question", 3, question=question, message="I got the kiwi."), log, "m"
        )
    # The end's words are its heading, not a message above it too.
    assert ended["ended"] == {"text": "The meal is done. Thank you!"}
    assert ended["message"] is None and ended["speak"] == "The meal is done. Thank you!"
    # Between screens nothing is spoken ("One moment." was); the outcome is said with
    # the question that follows it.
    assert working["speak"] == ""
    assert asking["speak"] == "I got the kiwi. Is this the kiwi?"
