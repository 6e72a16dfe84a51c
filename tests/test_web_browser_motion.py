"""The robot in motion, in Chromium: Escape is STOP, a lost page stops the robot, and a lost
robot link keeps STOP on screen until every goal is cancelled.

(A second press after STOP: ``test_web_browser_stop.py``.)

The simulated robot takes 5 s per attempt (``--motion-seconds 5``), so a test has
time to act while it moves; each stop must show in the log within about a second.
The dropped link runs against the loopback rosbridge robot (ada_feeding's names,
the goal held), once per way of pressing (touch, Enter, auto-scan, step-scan):
STOP pressed while the link is down stays on screen, the cancel is the first
message of the new link, and once the robot is back the person sees Stopped with
Back first (pressed that way, it sends no goal), not "Try again?".
"""

from __future__ import annotations

import time
from collections.abc import Callable

import pytest

from biteask.live.log import Event
from browser import (
    Browser,
    Meal,
    Page,
    Person,
    answers,
    choice_values,
    chromium_fixture,  # noqa: F401  (a fixture)
    expect,
    page_fixture,  # noqa: F401  (a fixture)
    question_kind,
    serve_fixture,  # noqa: F401  (a fixture)
    shown,
    wait_kind,
    wait_past,
)
from browser_ways import (
    WAY_IDS,
    WAYS,
    Way,
    answer_the_guesses,
    meal_on,
    press_first,
    press_stop,
    wait_released,
    way_page,
)
from browser_ways import to_motion as to_motion_by

pytestmark = pytest.mark.slow  # the slow tier: pytest -m 'not slow' leaves it out

#: How soon after the stop the log must hold the cancelled outcome.
STOP_WITHIN_S = 1.0
#: The server's heartbeat timeout in these tests: three of the page's 1 s beats, so a
#: renderer slowed by a busy machine does not lose one before the test means it to.
HEARTBEAT_S = 3.0
#: The motion screen's words while the robot's link is down and a goal may be active.
MAY_MOVE = "The robot may still be moving. I am stopping it."


def to_motion(page: Page, meal: Meal) -> Person:
    """Open the page and answer the item and the action (the guesses): the robot moves."""
    person = Person(page)
    page.goto(meal.url)
    answer_the_guesses(page, person)
    return person


def canceled(meal: Meal) -> list[Event]:
    """The robot outcomes the log holds with status CANCELED."""
    return [e for e in meal.events("robot_outcome") if e.data.get("status") == "CANCELED"]


def test_escape_during_motion_stops_the_robot_then_resume_moves_it_again(
    page: Page, serve: Callable[..., Meal]
) -> None:
    meal = serve("--motion-seconds", "5")
    person = to_motion(page, meal)
    assert meal.find("bite-1/t-1/robot") is not None
    # STOP is never held back by repeat suppression: pressed straight away.
    pressed = time.time()
    person.press("Escape", at_once=True)

    cancel = meal.wait_for(lambda: canceled(meal), timeout=5)[0]
    stops = meal.wait_for(lambda: meal.events("stop_pressed"))
    assert len(stops) == 1
    # The stop reached the robot at once, not when the 5 s motion would have ended.
    assert abs(cancel.at - stops[0].at) < STOP_WITHIN_S
    assert cancel.at - pressed < STOP_WITHIN_S
    # The cancel went out before the press was written (the log says how soon).
    assert 0 <= stops[0].data["cancel_ms"] < STOP_WITHIN_S * 1000

    stopped = wait_past(page, "")
    assert stopped.kind == "question"
    assert question_kind(page) == "stopped"
    assert stopped.heading == "Stopped. The robot is not moving."
    # Back, which moves nothing, first; Resume is taken only after the window after STOP.
    assert choice_values(page) == ["back", "resume"]
    page.wait_for_selector("#screen .hold-note", state="hidden")
    person.press("Digit2")  # Resume
    wait_kind(page, "motion")
    again = meal.wait_for(lambda: meal.find("bite-1/t-1/robot-2"))
    first = meal.find("bite-1/t-1/robot")
    assert first is not None
    # Resume sends the same food and action again.
    assert (again.data["food"], again.data["action"]) == (first.data["food"], first.data["action"])
    assert meal.events("answer")[-1].data["value"] == "resume"


def test_a_lost_heartbeat_during_motion_stops_the_robot(
    page: Page, serve: Callable[..., Meal]
) -> None:
    meal = serve("--motion-seconds", "8", "--heartbeat-timeout", str(HEARTBEAT_S))
    to_motion(page, meal)
    # The page is still there but its heartbeats no longer arrive (a dead network).
    page.route("**/heartbeat", lambda route: route.abort())
    cut = time.time()
    cancel = meal.wait_for(lambda: canceled(meal), timeout=10)[0]
    lost = meal.events("heartbeat_lost")
    assert len(lost) == 1
    # Stopped within the timeout of the last beat (which came before the cut), and well
    # before the 8 s motion would have ended.
    assert cancel.at - cut < HEARTBEAT_S + STOP_WITHIN_S + 0.5
    assert cancel.seq > lost[0].seq
    assert meal.events("stop_pressed") == []
    # The page, which still hears the server, offers Resume and Back.
    wait_past(page, "")
    assert question_kind(page) == "stopped"


def test_closing_the_page_during_motion_stops_the_robot(
    page: Page, serve: Callable[..., Meal]
) -> None:
    meal = serve("--motion-seconds", "8", "--heartbeat-timeout", str(HEARTBEAT_S))
    to_motion(page, meal)
    closed = time.time()
    page.close()
    cancel = meal.wait_for(lambda: canceled(meal), timeout=10)[0]
    assert len(meal.events("heartbeat_lost")) == 1
    assert cancel.at - closed < HEARTBEAT_S + STOP_WITHIN_S + 0.5


@pytest.mark.parametrize("way", WAYS, ids=WAY_IDS)
def test_a_dropped_robot_link_keeps_stop_until_every_goal_is_cancelled(
    chromium: Browser, serve: Callable[..., Meal], way: Way
) -> None:
    with way_page(chromium, way) as page, meal_on(serve, "loopback") as (meal, robot):
        assert robot is not None
        to_motion_by(page, meal, way)
        assert robot.goal_arrived.wait(20)
        robot.refusing = True  # the robot stays out of reach for a while
        robot.drop()
        # The arm may still move: STOP stays, and the page says so; no "Try again" yet.
        expect(page.locator(".layout-motion .message")).to_have_text(MAY_MOVE, timeout=10_000)
        # The person presses STOP their way: it stays, with the same words, while the link is down.
        press_stop(page, way)
        # The press is taken at once (the state's hold_s: the guard window runs), though
        # its cancel cannot reach the robot, and its record waits for it.
        with meal.server.api() as api:
            meal.wait_for(lambda: api.get(f"/api/sessions/{meal.sid}").json()["hold_s"] > 0)
        expect(page.locator("#stop")).to_be_visible()
        expect(page.locator(".layout-motion .message")).to_have_text(MAY_MOVE)
        # roslibpy tries again meanwhile, and is refused; the goal is still active.
        meal.wait_for(lambda: robot.refused >= 1, timeout=30)
        assert shown(page).kind == "motion"
        assert robot.active("AcquireFood") != []
        robot.refusing = False
        # roslibpy's reconnect backs off (1 s, 2.7 s, 7.4 s…): on a busy machine the link may
        # come back after the settle gave up (12 s), and the robot-unreachable screen came
        # first. Its "Look for the robot again" only looks (and cancels); then Stopped.
        page.wait_for_selector(
            "#screen[data-kind=question], #screen[data-kind=unreachable]", timeout=30_000
        )
        if shown(page).kind == "unreachable":
            wait_released(page)
            page.locator('#screen button.choice[value="retry"]').click()
        stopped = wait_kind(page, "question", timeout=30_000)
        # STOP was pressed while the robot was away: once it is back the person sees Stopped,
        # with Back first, not "Try again?" (which would send the goal again).
        assert question_kind(page) == "stopped", stopped.heading
        assert choice_values(page)[0] == "back"
        # Stopped came once the robot had no goal, after one cancel of every goal, which was
        # the first message of the new link; one AcquireFood goal was ever sent.
        assert robot.active("AcquireFood") == []
        assert robot.first_messages[-1]["service"] == "AcquireFood/_action/cancel_goal"
        assert robot.goals_and_cancels("AcquireFood")[0] == "goal"
        assert robot.goals_and_cancels("AcquireFood").count("goal") == 1
        # Back is first (focused, lit): one press, the person's way, after the window.
        wait_released(page)
        press_first(page, way)
        wait_past(page, stopped.question)
        back = answers(meal)[stopped.question]
        assert (back["value"], back["modality"]) == ("back", way.modality)
        assert len(meal.wait_for(lambda: meal.events("stop_pressed"), timeout=30)) == 1
        # Back sends nothing: the first goal is still the only one, never two at once.
        assert robot.goals_and_cancels("AcquireFood").count("goal") == 1
        assert robot.most_active == 1
