"""The four ways a person presses, and the robots a motion test runs against.

The STOP tests (``test_web_browser_stop.py``) and the dropped-link test
(``test_web_browser_motion.py``) each run once per :class:`Way` (touch, Enter,
auto-scan Space, step-scan Enter) and, where the robot matters, against both the
simulated robot and the loopback rosbridge robot that speaks ada_feeding's
names (:func:`meal_on`). Importing this module after ``browser`` keeps its skip
(no Playwright or no Chromium) first.
"""

from __future__ import annotations

from collections.abc import Callable, Iterator
from contextlib import contextmanager
from dataclasses import dataclass, field

from browser import (
    INIT_SCRIPT,
    SCREEN_TIMEOUT_MS,
    Browser,
    Meal,
    Page,
    Person,
    expect,
    settings_form,
    wait_kind,
    wait_past,
)
from rosbridge_server import RosbridgeLoopback

#: The person's guard window, long enough that the presses of a test fall in it on a loaded machine.
GUARD_S = 6.0
#: The simulated robot's motion: long, so STOP always comes in the middle of it.
MOTION = ("--motion-seconds", "20")


@dataclass(frozen=True)
class Way:
    """One way of pressing: the person's settings, and the key it presses (None: a tap)."""

    name: str
    #: As the log records the answer's ``modality``.
    modality: str
    key: str | None
    settings: dict[str, str] = field(default_factory=dict)

    @property
    def scans(self) -> bool:
        """Whether the page scans (a highlight, not the focus, says what a press presses)."""
        return "scan" in self.settings


WAYS = (
    Way("touch", "pointer", None),
    Way("enter", "keyboard", "Enter"),
    # A long dwell: the highlight stays on the scan's first target while the test looks.
    Way("auto-scan", "switch-auto", "Space", {"scan": "auto", "dwell_s": "30", "repeat_ms": "0"}),
    Way("step-scan", "switch-step", "Enter", {"scan": "step", "repeat_ms": "0"}),
)
WAY_IDS = [way.name for way in WAYS]
#: The robots of a motion test: ``--motion-seconds 20``, or a loopback robot holding its goal.
ROBOTS = ("simulated", "loopback")


@contextmanager
def way_page(chromium: Browser, way: Way) -> Iterator[Page]:
    """A fresh page with the harness's init script: a touch screen (a tablet) for a tap."""
    # The tablet of the issue (1180 x 820, landscape): STOP spans the width, the choices
    # sit on the right, where STOP was.
    width, height = (1180, 820) if way.key is None else (1024, 768)
    context = chromium.new_context(
        viewport={"width": width, "height": height}, has_touch=way.key is None
    )
    context.add_init_script(INIT_SCRIPT)
    context.set_default_timeout(SCREEN_TIMEOUT_MS)
    try:
        yield context.new_page()
    finally:
        context.close()


@contextmanager
def meal_on(
    serve: Callable[..., Meal], robot: str
) -> Iterator[tuple[Meal, RosbridgeLoopback | None]]:
    """A meal on the ``robot`` of :data:`ROBOTS`, and the loopback robot (None if simulated).

    The loopback robot speaks ada_feeding's names and holds each AcquireFood goal
    until it is cancelled, as an arm in motion does.
    """
    if robot == "simulated":
        yield serve(*MOTION), None
        return
    with RosbridgeLoopback() as loopback:
        loopback.speak_ada_feeding(hold=True)
        yield serve("--robot", f"rosbridge:127.0.0.1:{loopback.port}"), loopback


def to_motion(page: Page, meal: Meal, way: Way) -> Person:
    """Set the person's settings (``way``'s, the guard window), answer the guesses: it moves."""
    settings_form(page, meal, stop_guard_s=str(GUARD_S), **way.settings)
    assert meal.events("person_settings")[-1].data["stop_guard_s"] == GUARD_S
    person = Person(page, repeat_ms=int(way.settings.get("repeat_ms", "300")))
    answer_the_guesses(page, person)
    return person


def answer_the_guesses(page: Page, person: Person) -> None:
    """Answer the item and the action by number keys (the robot's guesses): the robot moves."""
    first = wait_kind(page, "question")
    person.press("Digit1")
    wait_past(page, first.question)
    person.press("Digit1")
    wait_kind(page, "motion")
    expect(page.locator("#stop")).to_be_visible()


def middle(page: Page, selector: str) -> tuple[float, float]:
    """The middle of the first element ``selector`` finds, on the screen."""
    box = page.locator(selector).first.bounding_box()
    assert box is not None, selector
    return box["x"] + box["width"] / 2, box["y"] + box["height"] / 2


def press_stop(page: Page, way: Way, spot: tuple[float, float] | None = None) -> None:
    """STOP, ``way``'s way: its key (STOP has the focus, or is the only scan target), or a
    tap on its middle, or on ``spot`` (where it was: a second tap lands on what is there now).
    """
    if way.key is None:
        page.touchscreen.tap(*(spot or middle(page, "#stop")))
    else:
        page.keyboard.press(way.key)


def press_first(page: Page, way: Way) -> None:
    """The question's first choice, ``way``'s way: a tap on it, or its key (focus, highlight)."""
    if way.key is None:
        page.touchscreen.tap(*middle(page, "#screen button.choice"))
    else:
        page.keyboard.press(way.key)


def wait_released(page: Page) -> None:
    """Until the guard window has passed on the page (its buttons are no longer held)."""
    page.wait_for_function(
        "() => !document.querySelector('#screen .held')"
        " && document.querySelector('#screen .hold-note')?.hidden !== false",
        timeout=(GUARD_S + 20) * 1000,
    )
