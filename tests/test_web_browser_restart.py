"""The server dies mid-meal (SIGKILL) and comes back on the same folder and port, in Chromium.

The page must say it is reconnecting while the server is down, find the server again
by itself (no reload), show the same question, and the meal must finish with every
answer given before the kill in the log exactly once.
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
    serve_fixture,  # noqa: F401  (a fixture)
    shown,
    wait_kind,
    wait_past,
)

pytestmark = pytest.mark.slow  # the slow tier: pytest -m 'not slow' leaves it out
#: Answers before the kill: the item, the action, "did I get it?" (yes).
BEFORE_KILL = 3


def test_a_killed_server_comes_back_and_the_page_reconnects_with_nothing_lost(
    page: Page, serve: Callable[..., Meal]
) -> None:
    meal = serve("--motion-seconds", "0.3")
    person = Person(page)
    page.goto(meal.url)
    current = wait_kind(page, "question")
    for _ in range(BEFORE_KILL):
        person.press("Digit1")
        current = wait_past(page, current.question)
    assert current.kind == "question"
    before = meal.events("answer")
    assert len(before) == BEFORE_KILL
    # A reload would forget this: it shows the page reconnected by itself.
    page.evaluate("window.__same_page = true")

    meal.server.kill()
    connection = page.locator("#connection")
    expect(connection).to_be_visible()
    expect(connection).to_have_attribute("role", "alert")
    meal.server.restart()
    expect(connection).to_be_hidden()
    expect(page.locator("#screen")).to_have_attribute("data-question", current.question)
    again = shown(page)
    assert (again.question, again.heading) == (current.question, current.heading)
    assert page.evaluate("window.__same_page") is True

    # The meal goes on from where it was, to the end.
    while current.kind != "ended":
        person.press("Digit1")
        current = wait_past(page, current.question)
    logged = meal.events("answer")
    # The answers given before the kill are still there, as they were, once each.
    assert logged[:BEFORE_KILL] == before
    keys = [e.data["question"] for e in logged]
    assert len(keys) == len(set(keys))
    questions = [e.data["id"] for e in meal.events("question")]
    assert sorted(set(questions)) == sorted(answers(meal))
    assert [e.data["reason"] for e in meal.events("stop")] == ["finished"]
