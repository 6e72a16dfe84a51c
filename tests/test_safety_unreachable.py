"""The robot out of reach, on the page: the safety model's engine, page and arm on virtual time.

The link drops during a motion and stays down: within the settle's bound the page says the robot
cannot be reached (STOP still on it, and a way to end the meal). The person presses STOP; the
robot comes back; looking for it again cancels its goal and the person sees "Stopped", Back
first, not "The robot is not connected... Try again?". A goal the arm refuses is said plainly.
On the code before, the screen stayed on the motion for ever (the settle never gave up).
"""

from __future__ import annotations

import tempfile
from collections.abc import Iterator
from pathlib import Path

import pytest

from biteask.live.questions import QuestionKind
from biteask.robot.safety import SETTLE_GIVE_UP_S
from biteask.web.views import END_MEAL, screen_view
from safety_model import Arm, ServerLife

pytest.importorskip("jinja2", reason="the page's templates need jinja2 (the [live] extra)")
import web_samples as samples

GUARD = 3.0


@pytest.fixture
def life() -> Iterator[tuple[ServerLife, Arm]]:
    with tempfile.TemporaryDirectory() as folder:
        arm = Arm()
        served = ServerLife.start(Path(folder) / "meal.db", arm, 1000.0, GUARD)
        yield served, arm
        served.dispose()


def _pass(life: ServerLife, seconds: float) -> None:
    """``seconds`` of virtual time with the page beating."""
    for _ in range(max(1, round(seconds / 0.5))):
        life.run(min(seconds, 0.5), life.robot.beat)


def _answer_first(life: ServerLife) -> None:
    screen = life.front.screen
    assert screen.question is not None, screen
    question = screen.question
    life.run(0.01, lambda: life.front.answer(question.id, question.choices[0].value, "pointer"))
    _pass(life, 0.1)


def _to_motion(life: ServerLife, arm: Arm) -> None:
    _pass(life, 0.1)
    while life.front.screen.kind == "question":
        _answer_first(life)
    assert life.front.screen.kind == "motion" and len(arm.goals) == 1


def test_a_robot_out_of_reach_is_said_so_then_stopped_comes_back_with_back_first(
    life: tuple[ServerLife, Arm],
) -> None:
    served, arm = life
    _to_motion(served, arm)
    arm.drop_link()
    _pass(served, 1.0)
    assert served.front.screen.kind == "motion" and served.front.screen.may_move  # within 2 s
    _pass(served, SETTLE_GIVE_UP_S + 1.0)
    screen = served.front.screen
    assert screen.kind == "unreachable", screen  # the goal may be active: STOP stays on it
    assert screen.question is not None and screen.question.kind is QuestionKind.UNREACHABLE
    view = screen_view(screen, served.engine.log, "s1")
    assert view["unreachable"] is not None and "emergency stop" in view["unreachable"]["text"]
    assert view["question"] is not None
    assert [c["text"] for c in view["question"]["controls"]] == [END_MEAL]
    html = samples.render("screen.html", samples.screen_context(dict(view)))
    assert 'data-kind="unreachable"' in html and "use the robot&#39;s own emergency stop" in html
    assert '<button id="stop"' in html and 'action="/s/demo/stop"' in html  # STOP stays
    assert 'value="stop"' in html and END_MEAL in html  # the meal ends by the q control
    served.run(0.01, lambda: served.loop.create_task(served.robot.cancel()))  # STOP
    arm.link_up = True
    _pass(served, GUARD + 0.5)
    _answer_first(served)  # look for the robot again: it only cancels
    _pass(served, 1.0)
    assert arm.goals == []
    stopped = served.front.screen.question
    assert stopped is not None and stopped.kind is QuestionKind.STOPPED, served.front.screen
    assert stopped.choices[0].value == "back"
    assert served.engine.log.events("robot_unreachable")


def test_ending_the_meal_from_the_unreachable_screen_ends_it(
    life: tuple[ServerLife, Arm],
) -> None:
    served, arm = life
    _to_motion(served, arm)
    arm.drop_link()
    _pass(served, SETTLE_GIVE_UP_S + 2.0)
    question = served.front.screen.question
    assert question is not None and question.kind is QuestionKind.UNREACHABLE
    served.run(0.01, lambda: served.front.answer(question.id, "stop", "pointer"))
    _pass(served, 1.0)
    assert served.task.done() and served.task.result() == "stop"


def test_a_goal_the_arm_refuses_is_said_plainly_and_is_no_attempt(
    life: tuple[ServerLife, Arm],
) -> None:
    served, arm = life
    arm.watchdog_ok = False
    _pass(served, 0.1)
    while served.front.screen.kind == "question" and not arm.refused:
        _answer_first(served)
    question = served.front.screen.question
    assert question is not None and question.text.startswith("The robot refused: AcquireFood")
    assert served.engine.log.events("robot_outcome") == []
    arm.watchdog_ok = True
    _answer_first(served)  # Try again
    assert served.front.screen.kind == "motion" and len(arm.goals) == 1
