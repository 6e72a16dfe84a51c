"""Switch access in Chromium: a whole meal by single-switch auto-scan, and by two-switch step-scan.

The person's settings are changed on the settings page itself (scan mode, the
shortest dwell of 0.5 s, no repeat suppression), then every answer is a switch
press: Space alone in auto-scan, timed to the highlight; Space to move and Enter to
choose in step-scan. The log must say which switch mode gave each answer.
"""

from __future__ import annotations

from collections.abc import Callable

import pytest

from browser import (
    Meal,
    Page,
    Person,
    answers,
    chromium_fixture,  # noqa: F401  (a fixture)
    expect,
    page_fixture,  # noqa: F401  (a fixture)
    question_kind,
    serve_fixture,  # noqa: F401  (a fixture)
    settings_form,
    shown,
    wait_past,
)

pytestmark = pytest.mark.slow  # the slow tier: pytest -m 'not slow' leaves it out
#: Which scan target to choose, by question kind: the robot's guess, except on the
#: action question, where the second choice shows that the highlight moved on.
TARGET_BY_KIND = {"action": 1}

#: A highlight that arrived this recently (ms) is fresh: the press lands well inside
#: the 500 ms dwell.
FRESH_MS = 150

FRESH_HIGHLIGHT = """([index, freshMs]) => {
  const targets = [...document.querySelectorAll('#screen [data-scan]')];
  const target = targets[index];
  return Boolean(target && target.classList.contains('scan-focus')
                 && target.getAttribute('aria-current') === 'true'
                 && performance.now() - window.__scanAt < freshMs);
}"""

HIGHLIGHTED = """() => [...document.querySelectorAll('#screen [data-scan]')]
  .findIndex(t => t.classList.contains('scan-focus'))"""


def target_value(page: Page, index: int) -> str:
    """The value the scan target ``index`` answers."""
    value = page.eval_on_selector_all("#screen [data-scan]", "(ts, i) => ts[i].value", arg=index)
    return str(value)


def eat_by_switch(page: Page, choose: Callable[[Person, int], None]) -> list[tuple[str, str]]:
    """Answer each question with ``choose(person, target index)``; the (question, value) pairs."""
    person = Person(page, repeat_ms=0)
    given: list[tuple[str, str]] = []
    current = wait_past(page, "")
    while current.kind != "ended":
        index = TARGET_BY_KIND.get(question_kind(page), 0)
        given.append((current.question, target_value(page, index)))
        choose(person, index)
        current = wait_past(page, current.question)
    return given


def auto_scan_press(person: Person, index: int) -> None:
    """Wait for the highlight to arrive on target ``index``, then press the one switch."""
    person.page.wait_for_function(FRESH_HIGHLIGHT, arg=[index, FRESH_MS])
    person.press("Space")


def step_scan_press(person: Person, index: int) -> None:
    """Space moves the highlight to target ``index``, Enter chooses it."""
    page = person.page
    page.wait_for_function(f"() => ({HIGHLIGHTED})() === 0")
    for step in range(index):
        person.press("Space")
        page.wait_for_function(f"() => ({HIGHLIGHTED})() === {step + 1}")
    person.press("Enter")


def check_meal(meal: Meal, given: list[tuple[str, str]], modality: str) -> None:
    """Every question shown was answered once, with the value chosen, by ``modality``."""
    logged = answers(meal)
    assert [e.data["id"] for e in meal.events("question")] == [q for q, _ in given]
    assert len(meal.events("answer")) == len(given)
    assert {q: logged[q]["value"] for q, _ in given} == dict(given)
    assert {a["modality"] for a in logged.values()} == {modality}
    assert [e.data["reason"] for e in meal.events("stop")] == ["finished"]


def test_a_whole_meal_by_single_switch_auto_scan(page: Page, serve: Callable[..., Meal]) -> None:
    meal = serve("--motion-seconds", "0.3")
    page.goto(meal.url)
    settings_form(page, meal, scan="auto", dwell_s="0.5", repeat_ms="0")
    assert meal.events("person_settings")[-1].data["scan"] == "auto"
    expect(page.locator("body")).to_have_class("person scan-auto")
    # The highlight moves by itself: from the first target to the second in one dwell.
    page.wait_for_function(FRESH_HIGHLIGHT, arg=[1, FRESH_MS], timeout=5000)

    given = eat_by_switch(page, auto_scan_press)
    check_meal(meal, given, "switch-auto")
    # The action question was answered by its second choice: the scan had moved on.
    actions = [v for q, v in given if q.endswith("/m2")]
    assert actions == ["skewer", "scoop"], given
    assert shown(page).kind == "ended"


def test_a_whole_meal_by_two_switch_step_scan(page: Page, serve: Callable[..., Meal]) -> None:
    meal = serve("--motion-seconds", "0.3")
    page.goto(meal.url)
    settings_form(page, meal, scan="step", repeat_ms="0")
    assert meal.events("person_settings")[-1].data["scan"] == "step"

    given = eat_by_switch(page, step_scan_press)
    check_meal(meal, given, "switch-step")
    assert [v for q, v in given if q.endswith("/m2")] == ["skewer", "scoop"], given
