"""A served meal with ``--target-sr``: the settings page's "Ask me less / Ask me more", in Chromium.

Each press moves m1's target SR by 0.05; the log holds a ``knob_target`` event with the
old and new target, the page shows the new level in plain words, the two buttons never
move, axe-core finds nothing serious, and the meal's next controller update runs at the
new target (and the person's settings keep it for the next meal).
"""

from __future__ import annotations

from collections.abc import Callable

import pytest

from browser import (
    Meal,
    Page,
    Person,
    chromium_fixture,  # noqa: F401  (a fixture)
    expect,
    page_fixture,  # noqa: F401  (a fixture)
    serve_fixture,  # noqa: F401  (a fixture)
    wait_kind,
    wait_past,
)

pytestmark = pytest.mark.slow  # the slow tier: pytest -m 'not slow' leaves it out


def _press(page: Page, name: str) -> None:
    with page.expect_navigation():
        page.get_by_role("button", name=name).click()
    page.wait_for_selector("#asking-level", state="attached")


def _boxes(page: Page) -> list[tuple[float, float, float, float]]:
    """Each button's place on the page (not the viewport): x, y, width, height."""
    out = []
    scroll_y = float(page.evaluate("window.scrollY"))
    for name in ("Ask me less", "Ask me more"):
        box = page.get_by_role("button", name=name).bounding_box()
        assert box is not None
        out.append((box["x"], box["y"] + scroll_y, box["width"], box["height"]))
    return out


def test_ask_me_more_and_less_move_the_target_and_the_log_shows_it(
    page: Page, serve: Callable[..., Meal]
) -> None:
    meal = serve("--motion-seconds", "0.3", "--rule-m1", "rule_2", "--target-sr", "m1=0.64")
    page.goto(f"{meal.url}/settings")
    level = page.locator("#asking-level p[data-scope=m1]")
    expect(level).to_contain_text("at most 36 wrong guesses in 100")
    boxes = _boxes(page)
    for box in boxes:
        assert box[3] >= 44 and box[2] >= 44  # large touch targets

    _press(page, "Ask me more")
    expect(level).to_contain_text("at most 31 wrong guesses in 100")
    assert _boxes(page) == boxes  # no button moved, none appeared where another was
    _press(page, "Ask me less")
    _press(page, "Ask me less")
    expect(level).to_contain_text("at most 41 wrong guesses in 100")
    assert _boxes(page) == boxes

    changes = [(e.data["old_target"], e.data["new_target"]) for e in meal.events("knob_target")]
    assert changes == [(0.64, 0.69), (0.69, 0.64), (0.64, 0.59)]
    # The position is where it was: a press changes the target, the bites move the knob.
    (start,) = meal.events("knob_start")
    assert {e.data["position"] for e in meal.events("knob_target")} == {start.data["position"]}
    assert meal.events("person_settings")[-1].data["asking"] == {"m1": 0.59}

    pytest.importorskip("axe_playwright_python", reason="axe needs axe-playwright-python")
    from axe_playwright_python.sync_playwright import Axe  # type: ignore[import-untyped]

    violations = Axe().run(page).response["violations"]
    assert [v["id"] for v in violations if v["impact"] in ("serious", "critical")] == []

    # The meal goes on: its first controller update runs at the person's new target.
    page.goto(meal.url)
    person = Person(page)
    current = wait_kind(page, "question")
    while not meal.events("knob_change") and current.kind != "ended":
        person.press("Digit1")
        current = wait_past(page, current.question)
    change = meal.wait_for(lambda: meal.events("knob_change"))[0]
    assert change.data["state"]["target"] == 0.59
    step = 1.0 * (change.data["failures"] - 0.41 * change.data["decisions"])
    assert change.data["new_position"] == pytest.approx(max(0.0, start.data["position"] + step))
