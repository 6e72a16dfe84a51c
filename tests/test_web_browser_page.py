"""The person's page in Chromium, as they see it: every choice in view on a tablet, the
largest text on a phone, STOP in forced colours, each text once, no Skip after a bite was
got, and nothing spoken but questions, outcomes, the motion and the end."""

from __future__ import annotations

from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

import pytest

from browser import (
    ASK_EVERYTHING,
    INIT_SCRIPT,
    SCREEN_TIMEOUT_MS,
    Browser,
    Meal,
    Page,
    Person,
    chromium_fixture,  # noqa: F401  (a fixture)
    page_fixture,  # noqa: F401  (a fixture)
    question_kind,
    serve_fixture,  # noqa: F401  (a fixture)
    settings_form,
    shown,
    wait_kind,
    wait_past,
)
from web_server import ServeProcess

pytestmark = pytest.mark.slow  # the slow tier: pytest -m 'not slow' leaves it out

#: Six items: "Is this the watermelon?" has seven choices (the guess, five others,
#: "Something else"), and its "Which food is it?" nine (eight foods and "More foods").
SIX_DISH = """schema = "biteask.dishes/1"

[[dishes]]
name = "six"
split = "test"
description = "Six items."
items = ["watermelon", "banana", "cantaloupe", "honeydew", "grape", "blueberry"]
"""
#: What the live region says, each time it changes (the page refills it after a swap).
ANNOUNCED = """
(() => {
  window.__announced = [];
  new MutationObserver(() => {
    const region = document.getElementById("announce");
    const text = region ? region.textContent : "";
    if (text && window.__announced[window.__announced.length - 1] !== text) {
      window.__announced.push(text);
    }
  }).observe(document, { subtree: true, childList: true, characterData: true });
})();
"""
BOXES = """() => [...document.querySelectorAll('#screen button')].map(b => {
  const r = b.getBoundingClientRect();
  return [b.value, r.left, r.top, r.right, r.bottom];
})"""


@pytest.fixture
def six(tmp_path: Path) -> Iterator[Meal]:
    dish = tmp_path / "six.toml"
    dish.write_text(SIX_DISH, encoding="utf-8")
    folder = tmp_path / "meals"
    folder.mkdir()
    options = ("--dishes", str(dish), "--dish", "six", "--seed", "0", *ASK_EVERYTHING)
    server = ServeProcess.start(folder, *options, "--motion-seconds", "120")
    yield Meal(server, "meal-1")
    server.stop()


def _context_page(chromium: Browser, **options: Any) -> Page:
    context = chromium.new_context(**options)
    context.add_init_script(INIT_SCRIPT)
    context.set_default_timeout(SCREEN_TIMEOUT_MS)
    return context.new_page()


def _all_in_view(page: Page, width: int, height: int) -> list[str]:
    boxes = page.evaluate(BOXES)
    assert boxes, "no button on the screen"
    for value, left, top, right, bottom in boxes:
        assert left >= 0 and top >= 0, value
        assert right <= width and bottom <= height, (value, right, bottom)
    return [str(b[0]) for b in boxes]


def test_every_choice_is_in_view_on_a_tablet(chromium: Browser, six: Meal) -> None:
    page = _context_page(chromium, viewport={"width": 1180, "height": 820})
    page.goto(six.url)
    now = wait_kind(page, "question")
    assert now.heading == "Is this the watermelon?"
    values = _all_in_view(page, 1180, 820)
    assert len([v for v in values if v not in ("skip", "done", "stop")]) == 7
    Person(page).press("Digit7")  # "Something else"
    wait_past(page, now.question)
    values = _all_in_view(page, 1180, 820)
    assert values[:9] == [
        *("watermelon", "banana", "cantaloupe", "honeydew", "grape", "blueberry"),
        *("strawberry", "oatmeal", "more"),
    ]
    assert page.evaluate("window.scrollY") == 0
    page.context.close()


def _sizes(page: Page) -> dict[str, Any]:
    return dict(
        page.evaluate(
            """() => {
      const se = document.scrollingElement;
      const px = sel => parseFloat(getComputedStyle(document.querySelector(sel)).fontSize);
      return {scroll: se.scrollWidth, client: se.clientWidth,
              choice: px('#screen button.choice'), control: px('#screen button.control')};
    }"""
        )
    )


def test_the_largest_text_grows_the_answers_at_320_px(chromium: Browser, six: Meal) -> None:
    page = _context_page(chromium, viewport={"width": 320, "height": 640})
    page.goto(six.url)
    wait_kind(page, "question")
    settings_form(page, six, text_size="100")
    small = _sizes(page)
    settings_form(page, six, text_size="200")
    assert page.evaluate("document.documentElement.className") == "text-200"
    large = _sizes(page)
    # No horizontal scroll, the answers larger, and never smaller than Skip, Done, Stop.
    assert large["scroll"] <= large["client"] == 320, large
    assert small["scroll"] <= small["client"], small
    assert large["choice"] > small["choice"] * 1.3, (small, large)
    assert large["choice"] >= large["control"], large
    page.context.close()


def _colours(page: Page, selector: str) -> tuple[str, str, str]:
    found = page.eval_on_selector(
        selector,
        "el => { const s = getComputedStyle(el);"
        " return [s.backgroundColor, s.borderTopWidth, s.borderTopStyle]; }",
    )
    return (str(found[0]), str(found[1]), str(found[2]))


def test_stop_is_distinct_in_forced_colours(chromium: Browser, six: Meal) -> None:
    page = _context_page(chromium, viewport={"width": 1180, "height": 820}, forced_colors="active")
    page.goto(six.url)
    now = wait_kind(page, "question")
    assert page.evaluate("matchMedia('(forced-colors: active)').matches")
    stop_now = _colours(page, "#screen .control-stop")
    others = {_colours(page, sel) for sel in (".control-skip", ".control-done", "button.choice")}
    # Its fill and its border both differ from every other button's.
    assert all(stop_now[0] != o[0] and stop_now[1:] != o[1:] for o in others), (stop_now, others)
    # The food (1), then the action (1): the robot moves and STOP fills the screen.
    person = Person(page)
    person.press("Digit1")
    now = wait_past(page, now.question)
    assert question_kind(page) == "action"
    person.press("Digit1")
    wait_kind(page, "motion")
    stop = _colours(page, "#stop")
    assert all(stop[0] != o[0] for o in others) and stop[2] == "double", (stop, others)
    page.context.close()


def test_each_text_once_no_skip_after_a_bite_got_and_nothing_idle_spoken(
    page: Page, serve: Callable[..., Meal]
) -> None:
    meal = serve()
    page.add_init_script(ANNOUNCED)
    page.goto(meal.url)
    settings_form(page, meal, speech=True)
    person = Person(page)
    now = wait_past(page, "")
    # Bite 1 (banana): 1 to the food, the action and "Did I get it?"; then the pace.
    while question_kind(page) != "continue":
        person.press("Digit1")
        now = wait_past(page, now.question)
    text = page.inner_text("#screen")
    controls = page.eval_on_selector_all("#screen button.control", "els => els.map(e => e.value)")
    assert text.count("I got the banana at the top.") == 1, text
    assert "Got it." not in text and now.heading == "Ready for the next bite?"
    # No food is left to skip: the meal is done, or stop.
    assert controls == ["done", "stop"]
    person.press("Digit1")
    now = wait_past(page, now.question)
    # Bite 2: the meal is done (its button focused, then Enter).
    page.focus("#screen button.control[value=done]")
    person.press("Enter")
    ended = wait_kind(page, "ended")
    text = page.inner_text("#screen")
    assert ended.heading == "The meal is done. Thank you!"
    assert text.count("The meal is done. Thank you!") == 1, text
    # The end is said too (once the page has taken the swap in: polled, not slept).
    page.wait_for_function(
        "() => window.__announced.at(-1) === 'The meal is done. Thank you!'"
        " && window.__speech.filter(s => s.call === 'speak').at(-1)?.text"
        " === 'The meal is done. Thank you!'"
    )
    spoken = [s["text"] for s in page.evaluate("window.__speech") if s["call"] == "speak"]
    announced = page.evaluate("window.__announced")
    for said in (spoken, announced):
        assert not any("One moment" in s for s in said), said
        assert sum("I got the banana at the top." in s for s in said) == 1, said
        assert said[-1] == "The meal is done. Thank you!"
    assert shown(page).kind == "ended"
