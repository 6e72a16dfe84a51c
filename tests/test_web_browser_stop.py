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
A last test lays the motion screen and the Stopped screen side by side on tablets,
laptops and a phone: Resume is nowhere in the area STOP took.
"""

from __future__ import annotations

import time
from collections.abc import Callable, Iterator

import pytest

from browser import (
    INIT_SCRIPT,
    SCREEN_TIMEOUT_MS,
    Browser,
    Meal,
    Page,
    Person,
    chromium_fixture,  # noqa: F401  (a fixture)
    expect,
    page_fixture,  # noqa: F401  (a fixture)
    question_kind,
    serve_fixture,  # noqa: F401  (a fixture)
    settings_form,
    wait_kind,
    wait_past,
)
from web_samples import SCREENS, FakeServer

#: The person's window, long enough that the presses below fall in it on a loaded machine.
GUARD_S = 6.0
#: The simulated robot's motion: long, so STOP always comes in the middle of it.
MOTION = ("--motion-seconds", "20")
STOPPED = "bite-1/t-1/robot/stopped"


@pytest.fixture(name="touch_page")
def touch_page_fixture(chromium: Browser) -> Iterator[Page]:
    """A fresh page on a touch screen (a tablet), with the harness's init script."""
    # The tablet of the issue (1180 x 820, landscape): STOP spans the width, the choices sit
    # on the right, where STOP was.
    context = chromium.new_context(viewport={"width": 1180, "height": 820}, has_touch=True)
    context.add_init_script(INIT_SCRIPT)
    context.set_default_timeout(SCREEN_TIMEOUT_MS)
    yield context.new_page()
    context.close()


def to_motion(page: Page, meal: Meal, **settings: str) -> Person:
    """Set the person's settings, answer the guesses by number keys: the robot moves."""
    settings_form(page, meal, stop_guard_s=str(GUARD_S), **settings)
    assert meal.events("person_settings")[-1].data["stop_guard_s"] == GUARD_S
    person = Person(page, repeat_ms=int(settings.get("repeat_ms", "300")))
    first = wait_kind(page, "question")
    person.press("Digit1")
    wait_past(page, first.question)
    person.press("Digit1")
    wait_kind(page, "motion")
    expect(page.locator("#stop")).to_be_visible()
    return person


def stop_spot(page: Page) -> tuple[float, float]:
    """The middle of STOP on the screen."""
    box = page.locator("#stop").bounding_box()
    assert box is not None
    return box["x"] + box["width"] / 2, box["y"] + box["height"] / 2


def press_twice_more(
    page: Page, press: Callable[[], None], last: Callable[[], None] | None = None
) -> float:
    """STOP by ``press``, the same press 0.4 s and 0.8 s later, and ``last`` (the same
    press by default) on the Stopped screen.

    Returns when STOP was pressed (``time.monotonic()``).
    """
    stopped_at = time.monotonic()
    press()
    for after in (0.4, 0.8):
        time.sleep(max(0.0, stopped_at + after - time.monotonic()))
        press()
    wait_past(page, "")
    assert question_kind(page) == "stopped"
    (last or press)()
    assert time.monotonic() - stopped_at < GUARD_S, "the presses came after the window"
    return stopped_at


def assert_held_and_safe(
    page: Page, meal: Meal, spot: tuple[float, float], focus: str | None = "back"
) -> None:
    """Within the window: held, ``focus`` focused, no Resume where STOP was; nothing was sent.

    After keys the focus is on Back; after taps it is where they landed (``focus`` None),
    never on Resume.
    """
    expect(page.locator("#screen .hold-note")).to_be_visible()
    focused = page.evaluate("document.activeElement && document.activeElement.value || null")
    assert focused != "resume"
    if focus is not None:
        assert focused == focus
    under_stop = page.evaluate(
        "([x, y]) => { const b = document.elementFromPoint(x, y)?.closest('button');"
        " return b ? b.value || b.id : null; }",
        list(spot),
    )
    assert under_stop != "resume"
    assert meal.find(f"{STOPPED}/answer") is None
    assert [e.key for e in meal.events("robot_command")] == ["bite-1/t-1/robot"]


def wait_released(page: Page) -> None:
    """Until the guard window has passed on the page (its buttons are no longer held)."""
    page.wait_for_function(
        "() => !document.querySelector('#screen .held')"
        " && document.querySelector('#screen .hold-note')?.hidden !== false",
        timeout=(GUARD_S + 20) * 1000,
    )


def assert_one_deliberate_back(meal: Meal, modality: str) -> None:
    """The only answer to the Stopped question is the press after the window; one command."""
    answer = meal.wait_for(lambda: meal.find(f"{STOPPED}/answer"))
    assert (answer.data["value"], answer.data["modality"]) == ("back", modality)
    stopped_answers = [e for e in meal.events("answer") if e.data["question"] == STOPPED]
    assert len(stopped_answers) == 1
    assert [e.key for e in meal.events("robot_command")] == ["bite-1/t-1/robot"]
    assert len(meal.events("stop_pressed")) >= 1


def test_a_second_touch_where_stop_was_does_not_resume(
    touch_page: Page, serve: Callable[..., Meal]
) -> None:
    page = touch_page
    meal = serve(*MOTION)
    to_motion(page, meal)
    spot = stop_spot(page)
    box = page.locator("#stop").bounding_box()
    assert box is not None

    def taps_all_over_stop() -> None:
        # A panicked hand lands anywhere STOP was: nine taps across its area.
        for fx in (0.15, 0.5, 0.85):
            for fy in (0.15, 0.5, 0.85):
                page.touchscreen.tap(box["x"] + fx * box["width"], box["y"] + fy * box["height"])

    press_twice_more(page, lambda: page.touchscreen.tap(*spot), taps_all_over_stop)
    assert_held_and_safe(page, meal, spot, focus=None)
    wait_released(page)
    # Where STOP was there is no Resume after the window either: a tap there moves nothing.
    back = page.locator("#screen button.choice[value=back]").bounding_box()
    assert back is not None
    page.touchscreen.tap(back["x"] + back["width"] / 2, back["y"] + back["height"] / 2)
    assert_one_deliberate_back(meal, "pointer")


def test_a_second_enter_after_stop_does_not_resume(page: Page, serve: Callable[..., Meal]) -> None:
    meal = serve(*MOTION)
    to_motion(page, meal)
    # STOP has the focus while the robot moves: Enter is STOP.
    assert page.evaluate("document.activeElement.id") == "stop"
    spot = stop_spot(page)
    press_twice_more(page, lambda: page.keyboard.press("Enter"))
    assert_held_and_safe(page, meal, spot)
    wait_released(page)
    page.keyboard.press("Enter")  # the focused choice: Back
    assert_one_deliberate_back(meal, "keyboard")


def test_a_second_auto_scan_press_after_stop_does_not_resume(
    page: Page, serve: Callable[..., Meal]
) -> None:
    meal = serve(*MOTION)
    # A long dwell: the highlight stays on the scan's first target while the test looks.
    to_motion(page, meal, scan="auto", dwell_s="30", repeat_ms="0")
    spot = stop_spot(page)
    press_twice_more(page, lambda: page.keyboard.press("Space"))
    assert_held_and_safe(page, meal, spot)
    assert page.eval_on_selector("#screen .scan-focus", "el => el.value") == "back"
    wait_released(page)
    assert page.eval_on_selector("#screen .scan-focus", "el => el.value") == "back"
    page.keyboard.press("Space")
    assert_one_deliberate_back(meal, "switch-auto")


def test_a_second_step_scan_enter_after_stop_does_not_resume(
    page: Page, serve: Callable[..., Meal]
) -> None:
    meal = serve(*MOTION)
    to_motion(page, meal, scan="step", repeat_ms="0")
    spot = stop_spot(page)
    press_twice_more(page, lambda: page.keyboard.press("Enter"))
    assert_held_and_safe(page, meal, spot)
    assert page.eval_on_selector("#screen .scan-focus", "el => el.value") == "back"
    wait_released(page)
    page.keyboard.press("Enter")
    assert_one_deliberate_back(meal, "switch-step")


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
