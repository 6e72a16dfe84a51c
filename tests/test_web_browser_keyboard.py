"""A whole meal by keyboard alone, a reload mid-question, a stale tab, and speech — in Chromium.

Each test runs a real ``biteask serve`` (two-item dish, every step asks, the person
says whether a bite was got) and checks the page and the session log together.
"""

from __future__ import annotations

import time
from collections.abc import Callable

import pytest

from browser import (
    SCREEN_TIMEOUT_MS,
    Meal,
    Page,
    Person,
    Route,
    Shown,
    answers,
    choice_values,
    chromium_fixture,  # noqa: F401  (a fixture)
    expect,
    page_fixture,  # noqa: F401  (a fixture)
    question_kind,
    serve_fixture,  # noqa: F401  (a fixture)
    settings_form,
    shown,
    wait_kind,
    wait_past,
)

pytestmark = pytest.mark.slow  # the slow tier: pytest -m 'not slow' leaves it out
#: Keys a keyboard user presses, turn by turn: (what to press, which choice it picks).
#: Enter and Space act on the focused button (the robot's guess has the focus); Tab then
#: Shift+Tab go there and back; a number key picks its choice wherever the focus is.
KEY_TURNS: tuple[tuple[tuple[str, ...], int], ...] = (
    (("Digit1",), 1),
    (("Digit2",), 2),
    (("Enter",), 1),
    (("Space",), 1),
    (("Tab", "Shift+Tab", "Enter"), 1),
)

GUESS_FOCUSED = (
    "() => document.activeElement && document.activeElement.matches("
    "'#screen button.choice[data-choice=\"1\"]')"
)


def answer_by_keys(person: Person, turn: int) -> tuple[Shown, str]:
    """Answer the shown question with the keys of ``turn``; the screen and the value picked."""
    page = person.page
    now = shown(page)
    values = choice_values(page)
    keys, number = KEY_TURNS[turn % len(KEY_TURNS)]
    # "No, try again" or "Something else" would make the meal longer: only take a second
    # choice on an action question, where every choice is a bite.
    if number > len(values) or (number > 1 and question_kind(page) != "action"):
        keys, number = ("Digit1",), 1
    page.wait_for_function(GUESS_FOCUSED)
    for key in keys:
        # Tab and Shift+Tab only move the focus: no press for the repeat window.
        if key.endswith("Tab"):
            page.keyboard.press(key)
        else:
            person.press(key)
    return now, values[number - 1]


def eat_by_keyboard(person: Person, first_turn: int = 0) -> list[tuple[str, str]]:
    """Answer every question until the meal ends; the (question, value) pairs given."""
    page = person.page
    given: list[tuple[str, str]] = []
    turn = first_turn
    current = wait_past(page, "")
    while current.kind != "ended":
        question, value = answer_by_keys(person, turn)
        given.append((question.question, value))
        turn += 1
        current = wait_past(page, question.question)
    return given


def test_a_whole_meal_by_keyboard_only(page: Page, serve: Callable[..., Meal]) -> None:
    meal = serve("--motion-seconds", "0.3")
    page.goto(meal.url)
    given = eat_by_keyboard(Person(page))

    expect(page.locator("#screen")).to_have_attribute("data-kind", "ended")
    # Two bites, each: the item, the action, "did I get it?" (the person says yes), and
    # "next bite?" between them: 7 questions, answered by the turns of KEY_TURNS in order
    # (turn 2 pressed 2 on bite 1's action: skewer, not the guess scoop; turn 6 is turn 1
    # again, 1 on bite 2's action: the guess skewer).
    assert [v for _, v in given] == [
        "banana", "skewer", "yes", "continue", "strawberry", "skewer", "yes",
    ]  # fmt: skip
    logged = answers(meal)
    shown_ids = [e.data["id"] for e in meal.events("question")]
    # Nothing lost, nothing doubled: each question shown has exactly one answer, the one
    # the keys picked, and every answer came from the keyboard.
    assert shown_ids == [q for q, _ in given]
    assert len(meal.events("answer")) == len(given)
    assert {q: logged[q]["value"] for q, _ in given} == dict(given)
    assert {a["modality"] for a in logged.values()} == {"keyboard"}
    # The robot was sent what the keys chose.
    command = meal.find("bite-1/t-1/robot")
    assert command is not None
    assert (command.data["food"], command.data["action"]) == ("banana", "skewer")
    stop = meal.events("stop")
    assert [e.data["reason"] for e in stop] == ["finished"]


def test_a_reload_mid_question_shows_the_same_question(
    page: Page, serve: Callable[..., Meal]
) -> None:
    meal = serve("--motion-seconds", "0.3")
    page.goto(meal.url)
    first = wait_kind(page, "question")
    answer_by_keys(Person(page), 0)
    second = wait_past(page, first.question)
    page.reload()
    again = wait_kind(page, "question")
    assert (again.question, again.heading) == (second.question, second.heading)
    assert again.version == second.version
    assert page.locator("#announce").inner_text().find(second.heading) >= 0
    # The reload answered nothing.
    assert list(answers(meal)) == [first.question]


def test_a_stale_tab_is_refused_and_changes_nothing(page: Page, serve: Callable[..., Meal]) -> None:
    meal = serve("--motion-seconds", "0.3")
    page.goto(meal.url)
    first = wait_kind(page, "question")
    stale = page.context.new_page()
    # The second tab hears no pushed screen, so it keeps showing the first question.
    stale.route("**/events", lambda route: route.abort())
    stale.goto(meal.url)
    assert shown(stale).question == first.question

    page.keyboard.press("Digit1")
    second = wait_past(page, first.question)
    before = meal.events()
    with stale.expect_response(lambda r: r.url.endswith("/answer")) as refused:
        stale.keyboard.press("Digit2")
    assert refused.value.status == 409
    # Nothing applied: the log is what it was, and the page still asks the second question.
    assert meal.events() == before
    assert shown(page).question == second.question
    # The stale tab fetches the question shown now instead.
    expect(stale.locator("#screen")).to_have_attribute("data-question", second.question)
    stale.close()


def spoken(page: Page) -> list[dict[str, str]]:
    """What the speech stub recorded."""
    calls: list[dict[str, str]] = page.evaluate("window.__speech")
    return calls


def hold_one(page: Page, held: list[Route], timeout_s: float = SCREEN_TIMEOUT_MS / 1000) -> None:
    """Wait until exactly one answer's request is held by the route (fail after ``timeout_s``).

    A page.wait_for_* cannot see a Python list, so Playwright is pumped in short
    waits until the condition holds; on a loaded machine that takes as long as it takes.
    """
    deadline = time.monotonic() + timeout_s
    while not held and time.monotonic() < deadline:
        page.wait_for_timeout(20)
    assert len(held) == 1, f"{len(held)} answers held after {timeout_s:.0f} s"


def test_speech_speaks_each_question_and_stops_on_an_answer(
    page: Page, serve: Callable[..., Meal]
) -> None:
    meal = serve("--motion-seconds", "0.3")
    page.goto(meal.url)
    settings_form(page, meal, speech=True)
    screens: list[Shown] = []
    person = Person(page)
    # Answers are held back on their way to the server, so no next screen can speak
    # before the test has seen what the press itself did.
    held: list[Route] = []
    page.route("**/answer", held.append)
    current = wait_kind(page, "question")
    for _ in range(4):
        page.wait_for_function(
            "t => (window.__speech || []).some(c => c.call === 'speak' && c.text.includes(t))",
            arg=current.heading,
        )
        expect(page.locator("#announce")).to_contain_text(current.heading)
        heard = len(spoken(page))
        screens.append(current)
        person.press("Digit1")
        # The press cancels whatever was being said (the answer has not even arrived).
        page.wait_for_function(
            "n => window.__speech.slice(n).some(c => c.call === 'cancel')", arg=heard
        )
        assert [c["call"] for c in spoken(page)[heard:]] == ["cancel"]
        # The cancel comes in the click, before the answer's request is even sent: wait
        # for the route to hold it (its handler runs only while Playwright is pumped).
        hold_one(page, held)
        held.pop().continue_()
        current = wait_past(page, current.question)
    texts = [c["text"] for c in spoken(page) if c["call"] == "speak"]
    # Each question was spoken once, when it came (the item, the action, "did I get it?",
    # and the continue question: four different sentences).
    for screen in screens:
        assert sum(screen.heading in text for text in texts) == 1, (screen.heading, texts)
    assert len({s.heading for s in screens}) == 4


def test_no_speech_when_it_is_off(page: Page, serve: Callable[..., Meal]) -> None:
    meal = serve("--motion-seconds", "0.3")
    page.goto(meal.url)
    first = wait_kind(page, "question")
    expect(page.locator("#announce")).to_contain_text(first.heading)
    page.keyboard.press("Digit1")
    second = wait_past(page, first.question)
    expect(page.locator("#announce")).to_contain_text(second.heading)
    assert [c for c in spoken(page) if c["call"] == "speak"] == []
