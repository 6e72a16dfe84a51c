"""axe-core on every screen a real meal reaches, and the researcher's live view, in Chromium.

One meal visits each kind of screen: the item, another item ("something else"), the
action, the robot in motion, STOP's Resume/Back question, "did I get it?", the
continue question and the end; then the settings page and the researcher's page. It
runs on the tablet (1180 x 820) and on a phone (320 x 640) at 200 % text, and audits the
Stopped screen within its guard window and after it.
axe-core (``axe-playwright-python``) must find no serious or critical violation on
any of them; a failure lists the screen and the rule ids.
"""

from __future__ import annotations

from collections.abc import Callable

import pytest

from browser import (
    SCREEN_TIMEOUT_MS,
    Browser,
    Locator,
    Meal,
    Page,
    Person,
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

pytest.importorskip("axe_playwright_python", reason="the axe tests need axe-playwright-python")
# axe-playwright-python ships no type information.
from axe_playwright_python.sync_playwright import Axe  # type: ignore[import-untyped]

pytestmark = pytest.mark.slow  # the slow tier: pytest -m 'not slow' leaves it out

#: The impacts that fail a screen.
BLOCKING = ("serious", "critical")


class Audit:
    """Runs axe on the page as it is now and keeps the blocking rule ids by screen name."""

    def __init__(self, page: Page) -> None:
        self.page = page
        self.axe = Axe()
        self.found: dict[str, list[str]] = {}
        self.screens: list[str] = []

    def check(self, name: str) -> None:
        """Audit the page now under ``name``."""
        results = self.axe.run(self.page)
        violations = results.response["violations"]
        # axe really ran its rules on this page (an empty page would pass vacuously).
        assert len(results.response["passes"]) > 10, name
        self.screens.append(name)
        ids = sorted(v["id"] for v in violations if v.get("impact") in BLOCKING)
        if ids:
            self.found[name] = ids


def screen_name(page: Page) -> str:
    """``question:<kind>`` or the screen's kind."""
    now = shown(page)
    return f"question:{question_kind(page)}" if now.kind == "question" else now.kind


def eat_and_audit(page: Page, audit: Audit) -> None:
    """A whole meal (see the module docstring), auditing each screen kind once."""
    person = Person(page)
    current = wait_past(page, "")
    while current.kind != "ended":
        name = screen_name(page)
        if name not in audit.screens:
            audit.check(name)
        if current.question == "bite-2/t-1/m1":
            # "Something else": the question that lists the other foods; then its first.
            person.press(f"Digit{choice_values(page).index('other') + 1}")
            current = wait_past(page, current.question)
            audit.check("question:label (something else)")
        elif current.question == "bite-1/t-1/m2":
            # The robot moves; STOP; Back.
            person.press("Digit1")
            wait_kind(page, "motion")
            audit.check("motion")
            person.press("Escape")
            current = wait_past(page, current.question)
            assert question_kind(page) == "stopped"
            audit.check("question:stopped")
            # No press is taken within the window after STOP; then 1 is Back.
            page.wait_for_selector("#screen .hold-note", state="hidden")
            audit.check("question:stopped (after the window)")
        person.press("Digit1")
        current = wait_past(page, current.question)
    audit.check("ended")


#: The screens of the issue: a tablet at the default text, a phone at the largest.
SIZES = {"tablet": (1180, 820, "125"), "phone": (320, 640, "200")}


@pytest.mark.parametrize("size", list(SIZES))
def test_axe_finds_no_serious_violation_on_any_screen_of_a_meal(
    chromium: Browser, serve: Callable[..., Meal], size: str
) -> None:
    width, height, text = SIZES[size]
    meal = serve("--motion-seconds", "3")
    context = chromium.new_context(viewport={"width": width, "height": height})
    context.set_default_timeout(SCREEN_TIMEOUT_MS)
    page = context.new_page()
    page.goto(meal.url)
    settings_form(page, meal, text_size=text)
    audit = Audit(page)
    eat_and_audit(page, audit)
    page.goto(f"{meal.url}/settings")
    audit.check("settings")
    page.goto(f"{meal.url}/researcher")
    expect(page.locator("#rows tr").first).to_be_visible()
    audit.check("researcher")

    expected = {
        "question:label",
        "question:label (something else)",
        "question:action",
        "motion",
        "question:stopped",
        "question:stopped (after the window)",
        "question:confirm",
        "question:continue",
        "ended",
        "settings",
        "researcher",
    }
    assert expected <= set(audit.screens), audit.screens
    context.close()
    assert audit.found == {}, audit.found


def test_the_researcher_view_updates_live_and_the_person_never_sees_a_link_to_it(
    page: Page, serve: Callable[..., Meal]
) -> None:
    meal = serve("--motion-seconds", "0.3")
    page.goto(meal.url)
    first = wait_kind(page, "question")
    researcher = page.context.new_page()
    researcher.goto(f"{meal.url}/researcher")
    rows = researcher.locator("#rows tr.asked")
    headings = [h.strip() for h in researcher.locator("thead th").all_inner_texts()]

    def cell(module: str, heading: str) -> Locator:
        """The cell under ``heading`` in the row of ``module``'s decision."""
        column = f"td:nth-child({headings.index('Module') + 1})"
        found = rows.filter(has=researcher.locator(column, has_text=module))
        return found.locator(f"td:nth-child({headings.index(heading) + 1})")

    expect(rows).to_have_count(1)
    expect(cell("m1", "Person's answer")).to_have_text("–")
    researcher.evaluate("window.__same_page = true")

    # The person answers: the m1 row gets the answer, a row for m2's decision appears.
    Person(page).press("Digit1")
    wait_past(page, first.question)
    expect(rows).to_have_count(2)
    expect(cell("m1", "Person's answer")).to_have_text("banana")
    expect(cell("m2", "Model's answer")).to_have_text("scoop")
    assert researcher.evaluate("window.__same_page") is True
    assert len(meal.events("decision")) == 2

    # Nothing on the person's page leads to the researcher's.
    assert page.locator("a[href*='researcher']").count() == 0
    assert "researcher" not in page.content().lower()
    settings = page.context.new_page()
    settings.goto(f"{meal.url}/settings")
    assert "researcher" not in settings.content().lower()
