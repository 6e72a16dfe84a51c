"""Nothing moves under a finger on the safety screens, in Chromium (issue 24, the page).

A tap aimed at Back used to land on Resume and start the arm: during the guard
window after STOP a note pushed Back down, and when the window ended the note
went and everything moved up (85 px on a 1180 x 820 tablet, 275 px on a phone at
200 % text), so Resume sat where Back's lower part had been.

Each test here stops a real meal (``biteask serve``, the simulated robot) at the
tablet (1180 x 820) and the phone (320 x 640, 200 % text) with a touch tap, then
records, on every animation frame for 5 s, which button lies under each point of
a grid (``document.elementFromPoint``) and every ``layout-shift`` entry Chromium
reports (a ``PerformanceObserver``, buffered). From that record:

- the tap sweep: a tap at every grid point, 0 to 5 s after STOP in 0.1 s steps,
  sends a goal when it lands on a Resume that takes presses and that was not the
  button drawn there for the whole second before; there must be none;
- the geometry rule: no point shows a button that takes presses where, within the
  last second, a different button was drawn (held or not);
- no layout shift at all on the motion and Stopped screens.

Real taps check the sweep's model: the issue's own tap (Back's lower edge, just
after the window) answers Back and sends nothing; and the walk of
``test_the_safety_screens_keep_every_button_in_place`` goes through motion,
Stopped in and after the window, the page's "Reconnecting…" and the robot's
"may still be moving" notes, and back, with the same geometry rule.
"""

from __future__ import annotations

import os
import time
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from dataclasses import dataclass
from typing import Any

import pytest

import safety_geometry
from browser import (
    INIT_SCRIPT,
    SCREEN_TIMEOUT_MS,
    Browser,
    Meal,
    Page,
    Person,
    answers,
    chromium_fixture,  # noqa: F401  (a fixture)
    question_kind,
    serve_fixture,  # noqa: F401  (a fixture)
    settings_form,
    wait_kind,
    wait_past,
)
from browser_ways import answer_the_guesses, middle
from web_samples import MOTION, PLATE, SCREENS, UNREACHABLE_BARE, FakeServer, screen

pytestmark = pytest.mark.slow  # the slow tier: pytest -m 'not slow' leaves it out

#: The guard window of these tests (the default).
GUARD_S = 3.0
#: How long after STOP the record runs (the sweep's taps: 0 to 5 s in 0.1 s steps).
SWEEP_S = 5.0
#: A button must have been drawn where it is for this long before it may take a tap.
SETTLED_MS = 1000.0


@dataclass(frozen=True)
class View:
    """A screen size and the person's text size."""

    name: str
    width: int
    height: int
    text_size: str


VIEWS = (View("tablet", 1180, 820, "125"), View("phone", 320, 640, "200"))
VIEW_IDS = [v.name for v in VIEWS]
STOPPED = "bite-1/t-1/robot/stopped"
MAY_MOVE = "The robot may still be moving. I am stopping it."

#: Installs the recorder: every frame, the button under each grid point (its id or value;
#: "held:" in front when it takes no press now), and every layout-shift entry.
RECORDER = """
(grid) => {
  window.__shifts = [];
  new PerformanceObserver((list) => {
    for (const e of list.getEntries()) {
      window.__shifts.push({
        at: e.startTime, value: e.value, input: e.hadRecentInput,
        kind: document.getElementById("screen")?.dataset.kind || "",
        sources: (e.sources || []).map((s) => s.node
          ? (s.node.id || s.node.className || s.node.nodeName) + ""
          : "?"),
      });
    }
  }).observe({ type: "layout-shift", buffered: true });
  window.__from = performance.now();
  window.__stopAt = null;
  document.addEventListener("click", (e) => {
    if (window.__stopAt === null && e.target.closest && e.target.closest("#stop")) {
      window.__stopAt = performance.now();
    }
  }, true);
  const name = (x, y) => {
    const b = document.elementFromPoint(x, y)?.closest("button, a");
    if (!b) return "";
    const n = b.id || b.value || b.getAttribute("href") || "?";
    const held = b.classList.contains("held") || b.getAttribute("aria-disabled") === "true";
    return held ? "held:" + n : n;
  };
  window.__geom = [];
  window.__recording = true;
  const tick = () => {
    if (!window.__recording) return;
    const kind = document.getElementById("screen")?.dataset.kind || "";
    window.__geom.push([performance.now(), kind, grid.map(([x, y]) => name(x, y))]);
    requestAnimationFrame(tick);
  };
  requestAnimationFrame(tick);
}
"""

Sample = tuple[float, str, list[str]]


def grid(view: View, columns: int = 9, rows: int = 13) -> list[tuple[float, float]]:
    """Points across the whole viewport, inset from its edges."""
    return [
        (view.width * (c + 0.5) / columns, view.height * (r + 0.5) / rows)
        for r in range(rows)
        for c in range(columns)
    ]


def base(name: str) -> str:
    """The button a sample names, held or not."""
    return name.removeprefix("held:")


def live(name: str) -> bool:
    """Whether the sampled button takes a press now."""
    return bool(name) and not name.startswith("held:")


def at(samples: list[Sample], t: float) -> Sample:
    """The last sample drawn at or before ``t`` (performance.now() ms)."""
    found = samples[0]
    for sample in samples:
        if sample[0] > t:
            break
        found = sample
    return found


def drawn_within(samples: list[Sample], point: int, start: float, end: float) -> set[str]:
    """The buttons (held or not) drawn at ``point`` from ``start`` to ``end``."""
    names = {base(at(samples, start)[2][point])}
    names |= {base(s[2][point]) for s in samples if start <= s[0] <= end}
    return names - {""}


def sweep_goals(samples: list[Sample], stop_at: float) -> list[tuple[float, int]]:
    """The sweep's taps (0 to 5 s after STOP, 0.1 s apart, every point) that send a goal.

    A tap sends a goal when it lands on a Resume that takes presses and that was not
    the only button drawn at that point for the whole second before.
    """
    goals = []
    for step in range(round(SWEEP_S * 10) + 1):
        t = stop_at + step * 100.0
        names = at(samples, t)[2]
        for point, name in enumerate(names):
            if name != "resume":
                continue
            if drawn_within(samples, point, t - SETTLED_MS, t) != {"resume"}:
                goals.append((step / 10, point))
    return goals


def moved_under(samples: list[Sample], start: float = 0.0) -> list[tuple[float, int, str, str]]:
    """Every (time, point, was, now) where a button taking presses is drawn at a point at
    which a different button was drawn within the second before."""
    found = []
    for sample in samples:
        t, _, names = sample
        if t < start:
            continue
        for point, name in enumerate(names):
            # STOP under a finger is never a danger: a tap on it stops the robot.
            if not live(name) or name == "stop":
                continue
            others = drawn_within(samples, point, t - SETTLED_MS, t) - {base(name)}
            if others:
                found.append((t, point, sorted(others)[0], name))
    return found


@contextmanager
def touch_page(chromium: Browser, view: View) -> Iterator[Page]:
    """A touch screen of ``view``'s size, with the harness's init script."""
    context = chromium.new_context(
        viewport={"width": view.width, "height": view.height}, has_touch=True
    )
    context.add_init_script(INIT_SCRIPT)
    context.set_default_timeout(SCREEN_TIMEOUT_MS)
    try:
        yield context.new_page()
    finally:
        context.close()


def to_motion(page: Page, meal: Meal, view: View) -> None:
    """The person's text size and guard window, then the guesses: the robot moves."""
    page.goto(meal.url)
    settings_form(page, meal, text_size=view.text_size, stop_guard_s=str(GUARD_S))
    answer_the_guesses(page, Person(page))


def record(page: Page, view: View) -> None:
    """Start the recorder (see :data:`RECORDER`) on ``view``'s grid."""
    page.evaluate(RECORDER, [list(p) for p in grid(view)])


def recorded(page: Page) -> tuple[list[Sample], list[dict[str, Any]], float]:
    """Stop the recorder: its samples, the layout shifts since it started, and STOP's time."""
    page.evaluate("window.__recording = false")
    samples = [
        (float(t), str(k), [str(n) for n in names])
        for t, k, names in page.evaluate("window.__geom")
    ]
    since = float(page.evaluate("window.__from"))
    shifts = [s for s in page.evaluate("window.__shifts") if float(s["at"]) >= since]
    stop_at = page.evaluate("window.__stopAt")
    return samples, shifts, float(stop_at) if stop_at is not None else since


def stop_by_tap(page: Page) -> None:
    """A tap on STOP's middle; the Stopped question follows."""
    page.touchscreen.tap(*middle(page, "#stop"))
    wait_past(page, "")
    assert question_kind(page) == "stopped"


@pytest.mark.parametrize("view", VIEWS, ids=VIEW_IDS)
def test_no_tap_after_stop_lands_on_a_resume_that_moved_there(
    chromium: Browser, serve: Callable[..., Meal], view: View
) -> None:
    meal = serve("--motion-seconds", "30")
    with touch_page(chromium, view) as page:
        to_motion(page, meal, view)
        record(page, view)
        stop_by_tap(page)
        time.sleep(SWEEP_S + 0.3)
        samples, shifts, stop_at = recorded(page)
    goals = sweep_goals(samples, stop_at)
    moved = moved_under(samples, stop_at)
    taps = (round(SWEEP_S * 10) + 1) * len(grid(view))
    print(f"{view.name}: {taps} taps, {len(goals)} goals; {len(moved)} moved; shifts {shifts}")
    assert goals == [], (len(goals), goals[:10])
    assert moved == [], (len(moved), moved[:10])
    assert shifts == [], shifts
    # Nothing was answered: the sweep only looked.
    assert meal.find(f"{STOPPED}/answer") is None


@pytest.mark.parametrize("view", VIEWS, ids=VIEW_IDS)
def test_a_tap_at_backs_lower_edge_just_after_the_window_answers_back(
    chromium: Browser, serve: Callable[..., Meal], view: View
) -> None:
    meal = serve("--motion-seconds", "30")
    with touch_page(chromium, view) as page:
        to_motion(page, meal, view)
        stopped_at = time.monotonic()
        stop_by_tap(page)
        box = page.locator("#screen button.choice[value=back]").bounding_box()
        assert box is not None
        # Back's lower edge as drawn in the window, in view (a phone may show only its top).
        x = box["x"] + box["width"] / 2
        y = min(box["y"] + box["height"] - 6, view.height - 6)
        assert page.locator("#screen .held").count() > 0, "the window was over before the tap"
        time.sleep(max(0.0, stopped_at + GUARD_S + 0.15 - time.monotonic()))
        page.touchscreen.tap(x, y)
        time.sleep(1.0)
        got = answers(meal).get(STOPPED)
        # Back, or nothing (a tap the page still held): never Resume, never a second command.
        assert got is None or got["value"] == "back", got
        assert [e.key for e in meal.events("robot_command")] == ["bite-1/t-1/robot"]


def test_the_safety_screens_keep_every_button_in_place(
    chromium: Browser, serve: Callable[..., Meal]
) -> None:
    view = VIEWS[0]
    meal = serve("--motion-seconds", "30")
    with touch_page(chromium, view) as page:
        to_motion(page, meal, view)
        record(page, view)
        # The page loses its server for a moment during the motion, then finds it again.
        page.evaluate("document.body.dispatchEvent(new CustomEvent('htmx:sseError'))")
        time.sleep(1.5)
        page.evaluate("document.body.dispatchEvent(new CustomEvent('htmx:sseOpen'))")
        time.sleep(1.5)
        stop_by_tap(page)
        time.sleep(GUARD_S + 1.5)
        # After the window: Resume, pressed where it has been drawn for seconds, moves again.
        page.touchscreen.tap(*middle(page, "#screen button.choice[value=resume]"))
        wait_kind(page, "motion")
        time.sleep(1.5)
        samples, shifts, _ = recorded(page)
    moved = moved_under(samples)
    print(f"walk: {len(samples)} frames, {len(moved)} moved; shifts {shifts}")
    assert moved == [], (len(moved), moved[:10])
    assert shifts == [], shifts


#: Every text the countdown's live region takes, in order (each time it is set).
HOLD_SAID = """
(() => {
  window.__holdSaid = [];
  document.addEventListener("DOMContentLoaded", () => {
    const region = document.getElementById("hold-announce");
    new MutationObserver(() => {
      if (region.textContent) window.__holdSaid.push(region.textContent);
    }).observe(region, { childList: true, characterData: true, subtree: true });
  });
})();
"""


def test_the_guard_window_counts_down_on_screen_and_in_a_polite_live_region(
    chromium: Browser, serve: Callable[..., Meal]
) -> None:
    view, guard_s = VIEWS[0], 12
    meal = serve("--motion-seconds", "30")
    with touch_page(chromium, view) as page:
        page.add_init_script(HOLD_SAID)
        page.goto(meal.url)
        settings_form(page, meal, stop_guard_s=str(guard_s))
        answer_the_guesses(page, Person(page))
        stop_by_tap(page)
        region = page.locator("#hold-announce")
        assert region.get_attribute("aria-live") == "polite"
        slot = page.locator("#screen .hold-slot")
        first_box = slot.bounding_box()
        seen: list[int] = []
        while True:
            # Read at once: whether the countdown shows, its words, and its seconds.
            showing, text, left = page.eval_on_selector(
                "#screen .hold-note",
                "el => [!el.hidden, el.textContent, el.querySelector('.hold-left').textContent]",
            )
            if not showing:
                break
            assert "Resume can move the robot again in" in text, text
            seen.append(int(left))
            # The slot never changes its size or place while the seconds go down.
            assert slot.bounding_box() == first_box
            time.sleep(0.5)
        assert page.locator("#screen .hold-over").inner_text() == "The buttons work again."
        assert slot.bounding_box() == first_box
        said = page.evaluate("window.__holdSaid")
    # Every second is shown, counting down from the window to 1.
    assert seen == sorted(seen, reverse=True) and seen[0] >= guard_s - 1 and seen[-1] == 1, seen
    assert set(range(1, guard_s - 1)) <= set(seen), seen
    # Said at the start, at 10 and 5 seconds left, and at the end: not every second.
    wait = "Resume can move the robot again in {} seconds."
    assert said[0] in (wait.format(guard_s), wait.format(guard_s - 1)), said
    assert said[1:] == [wait.format(10), wait.format(5), "The buttons work again."], said


def geometry_forms() -> dict[str, tuple[dict[str, Any], int]]:
    """Each form of :mod:`safety_geometry`: its sample screen and hold_ms when rendered."""
    moving = screen("motion", 5, motion={**MOTION, "note": MAY_MOVE}, plate=PLATE)
    return {
        "motion": (SCREENS["motion"], 0),
        "motion:may-move": (moving, 0),
        "question:label": (SCREENS["label-question"], 0),
        "question:action": (SCREENS["action-question"], 0),
        "question:confirm": (SCREENS["confirm-question"], 0),
        "question:retry": (SCREENS["retry-question"], 0),
        "question:continue": (SCREENS["continue-question"], 0),
        "question:stopped": (SCREENS["stopped-question"], 0),
        "question:stopped:held": (SCREENS["stopped-question"], 30_000),
        "working": (SCREENS["working"], 0),
        "ended": (SCREENS["ended"], 0),
        "unreachable": (SCREENS["unreachable"], 0),
        "unreachable:bare": (screen("unreachable", 11, unreachable=UNREACHABLE_BARE), 0),
    }


def test_the_state_machines_geometry_is_the_pages(chromium: Browser) -> None:
    drawn: dict[str, list[str]] = {}
    context = chromium.new_context(
        viewport={"width": safety_geometry.WIDTH, "height": safety_geometry.HEIGHT}
    )
    try:
        page = context.new_page()
        for form, (shown, hold_ms) in geometry_forms().items():
            with FakeServer(shown, {"text_size": safety_geometry.TEXT_SIZE}) as server:
                server.state.hold_ms = hold_ms
                page.goto(server.url)
                page.wait_for_selector("#screen", state="attached")
                points = [list(p) for p in safety_geometry.points()]
                drawn[form] = [str(r) for r in page.evaluate(safety_geometry.ROLES_JS, points)]
    finally:
        context.close()
    if os.environ.get("BITEASK_WRITE_GEOMETRY") == "1":
        safety_geometry.write(drawn)
    table = safety_geometry.load()
    assert set(table) == set(drawn), (sorted(table), sorted(drawn))
    changed = {
        form: [i for i, (a, b) in enumerate(zip(roles, table[form], strict=True)) if a != b]
        for form, roles in drawn.items()
    }
    assert all(not c for c in changed.values()), f"the page is not the table: {changed}"
    # The Stopped screen has one geometry within its guard window and after it.
    assert table["question:stopped:held"] == table["question:stopped"]
