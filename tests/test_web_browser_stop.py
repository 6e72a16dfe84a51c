"""STOP stays stopped, in Chromium: a second press right after STOP moves nothing.

A panicked double press, a tremor, or a key buffered behind STOP used to land on
"Resume", which the Stopped screen put first, focused and highlighted, where STOP
was, and the robot moved again. Now, after STOP, no press but STOP is taken for the
person's guard window (here 6 s, set on the settings page; 3 s by default), and
the Stopped screen's first, focused and scan-start choice is Back, which moves
nothing. Each test stops a motion by touch, Enter, auto-scan Space or step-scan
Enter, presses the same way again 0.4 s and 0.8 s after STOP and once more on the
Stopped screen, then, once the window has passed, presses once on purpose: the
log holds that one deliberate answer (Back) and one robot command, never a second.
Each runs against the simulated robot and against the loopback rosbridge robot
(ada_feeding's names, the goal held until cancelled), which says on its side that
it got one AcquireFood goal, then only cancels, and has none left.
A last test lays the motion screen and the Stopped screen side by side on tablets,
laptops and a phone: Resume is nowhere in the area STOP took.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from functools import partial
from typing import TYPE_CHECKING

import pytest

from browser import (
    Browser,
    Meal,
    Page,
    chromium_fixture,  # noqa: F401  (a fixture)
    expect,
    question_kind,
    serve_fixture,  # noqa: F401  (a fixture)
    wait_past,
)
from browser_ways import (
    GUARD_S,
    ROBOTS,
    WAY_IDS,
    WAYS,
    Way,
    meal_on,
    middle,
    press_first,
    press_stop,
    to_motion,
    wait_released,
    way_page,
)
from rosbridge_server import RosbridgeLoopback
from web_samples import SCREENS, FakeServer

pytestmark = pytest.mark.slow  # the slow tier: pytest -m 'not slow' leaves it out

if TYPE_CHECKING:  # only a type: at run time Playwright is imported after browser's skip
    from playwright.sync_api import FloatRect

STOPPED = "bite-1/t-1/robot/stopped"


def press_twice_more(page: Page, press: Callable[[], None], last: Callable[[], None]) -> float:
    """STOP by ``press``, the same press 0.4 s and 0.8 s later, and ``last`` on the Stopped screen.

    Returns when STOP was pressed (``time.monotonic()``).
    """
    stopped_at = time.monotonic()
    press()
    for after in (0.4, 0.8):
        time.sleep(max(0.0, stopped_at + after - time.monotonic()))
        press()
    wait_past(page, "")
    assert question_kind(page) == "stopped"
    last()
    assert time.monotonic() - stopped_at < GUARD_S, "the presses came after the window"
    return stopped_at


def taps_all_over_stop(page: Page, box: FloatRect) -> None:
    """A panicked hand lands anywhere STOP was (``box``): nine taps across its area."""
    for fx in (0.15, 0.5, 0.85):
        for fy in (0.15, 0.5, 0.85):
            page.touchscreen.tap(box["x"] + fx * box["width"], box["y"] + fy * box["height"])


def assert_held_and_safe(page: Page, meal: Meal, spot: tuple[float, float], way: Way) -> None:
    """Within the window: held, no Resume focused, lit or where STOP was; nothing was sent.

    After keys the focus is on Back (and the scan's highlight, when scanning); after
    taps it is where they landed, never on Resume.
    """
    expect(page.locator("#screen .hold-note")).to_be_visible()
    focused = page.evaluate("document.activeElement && document.activeElement.value || null")
    assert focused != "resume"
    if way.key is not None:
        assert focused == "back"
    if way.scans:
        assert page.eval_on_selector("#screen .scan-focus", "el => el.value") == "back"
    under_stop = page.evaluate(
        "([x, y]) => { const b = document.elementFromPoint(x, y)?.closest('button');"
        " return b ? b.value || b.id : null; }",
        list(spot),
    )
    assert under_stop != "resume"
    assert meal.find(f"{STOPPED}/answer") is None
    assert [e.key for e in meal.events("robot_command")] == ["bite-1/t-1/robot"]


def assert_one_deliberate_back(meal: Meal, modality: str) -> None:
    """The only answer to the Stopped question is the press after the window; one command."""
    answer = meal.wait_for(lambda: meal.find(f"{STOPPED}/answer"))
    assert (answer.data["value"], answer.data["modality"]) == ("back", modality)
    stopped_answers = [e for e in meal.events("answer") if e.data["question"] == STOPPED]
    assert len(stopped_answers) == 1
    assert [e.key for e in meal.events("robot_command")] == ["bite-1/t-1/robot"]
    assert len(meal.events("stop_pressed")) >= 1


def assert_one_goal_cancelled(robot: RosbridgeLoopback) -> None:
    """On the robot's side: one AcquireFood goal came, then only cancels; none is active."""
    came = robot.goals_and_cancels("AcquireFood")
    assert came[0] == "goal" and came.count("goal") == 1, came
    assert "cancel" in came, came
    assert robot.active("AcquireFood") == []
    assert robot.most_active == 1


@pytest.mark.parametrize("robot", ROBOTS)
@pytest.mark.parametrize("way", WAYS, ids=WAY_IDS)
def test_a_second_press_after_stop_does_not_resume(
    chromium: Browser, serve: Callable[..., Meal], way: Way, robot: str
) -> None:
    with way_page(chromium, way) as page, meal_on(serve, robot) as (meal, loopback):
        to_motion(page, meal, way)
        # STOP has the focus while the robot moves (and is the only scan target): a key is STOP.
        if way.key is not None:
            assert page.evaluate("document.activeElement.id") == "stop"
        spot = middle(page, "#stop")
        box = page.locator("#stop").bounding_box()
        assert box is not None
        stop = partial(press_stop, page, way, spot)  # the same press each time
        again = (lambda: taps_all_over_stop(page, box)) if way.key is None else stop
        press_twice_more(page, stop, again)
        assert_held_and_safe(page, meal, spot, way)
        if loopback is not None:
            assert_one_goal_cancelled(loopback)
        wait_released(page)
        if way.scans:
            assert page.eval_on_selector("#screen .scan-focus", "el => el.value") == "back"
        # Back is first (focused, lit, and for a tap nowhere near Resume): one deliberate press.
        press_first(page, way)
        assert_one_deliberate_back(meal, way.modality)
        # Back asks for the food again: the robot was sent nothing more.
        wait_past(page, STOPPED)
        if loopback is not None:
            assert_one_goal_cancelled(loopback)


def _rect(page: Page, selector: str) -> dict[str, float]:
    box = page.locator(selector).bounding_box()
    assert box is not None, selector
    return {"x": box["x"], "y": box["y"], "width": box["width"], "height": box["height"]}


def _overlap(a: dict[str, float], b: dict[str, float]) -> bool:
    return not (
        b["x"] >= a["x"] + a["width"]
        or b["x"] + b["width"] <= a["x"]
        or b["y"] >= a["y"] + a["height"]
        or b["y"] + b["height"] <= a["y"]
    )


@pytest.mark.parametrize(
    ("width", "height"),
    [(1024, 768), (1180, 820), (1366, 768), (1920, 1080), (820, 1180), (768, 1024), (390, 844)],
)
def test_resume_is_nowhere_stop_was(chromium: Browser, width: int, height: int) -> None:
    context = chromium.new_context(viewport={"width": width, "height": height})
    try:
        with (
            FakeServer(SCREENS["motion"]) as motion,
            FakeServer(SCREENS["stopped-question"]) as stopped,
        ):
            page = context.new_page()
            page.goto(motion.url)
            stop = _rect(page, "#stop")
            page.goto(stopped.url)
            resume = _rect(page, "#screen button.choice[value=resume]")
            assert not _overlap(stop, resume), (stop, resume)
            # The first choice, which has the focus, is Back.
            first = page.eval_on_selector("#screen button.choice", "el => el.value")
            assert first == "back"
            assert page.evaluate("document.activeElement.value") == "back"
    finally:
        context.close()
