"""Every screen on a phone at the largest text, and on the tablet, in Chromium (issue 24).

At 320 x 640 with 200 % text STOP used to wrap one letter per line (625 px tall,
only a sliver of it on screen), the first answer of a question was not fully in
view, words broke inside ("watermel|on") and Settings scrolled sideways (388 px of
content in 320 px). Each screen the person can see (the samples of
``web_samples.py``, a question about the longest food word of the catalog, the
motion screen with its "may still be moving" note and with "Reconnecting…", the
Stopped screen within its guard window and after it, and Settings) is loaded here
at both sizes, and each must hold:

- STOP on one line, wholly in view;
- the question's first answer wholly in view;
- no word broken inside (a word's characters on two lines), and the styles that say
  so: ``overflow-wrap: normal``, ``word-break: normal``, ``hyphens: manual``;
- no page wider than the screen (``scrollWidth`` ≤ the viewport's width);
- no serious or critical axe-core violation (the screens a meal reaches are audited in
  ``test_web_browser_axe.py`` too; these add the notes and "Reconnecting…").
"""

from __future__ import annotations

import copy
from collections.abc import Iterator
from contextlib import contextmanager
from typing import Any

import pytest

from browser import Browser, Page, chromium_fixture  # noqa: F401  (a fixture)
from web_samples import MOTION, PLATE, SCREENS, STOPPED, FakeServer, screen

pytest.importorskip("axe_playwright_python", reason="the axe tests need axe-playwright-python")
# axe-playwright-python ships no type information.
from axe_playwright_python.sync_playwright import Axe  # type: ignore[import-untyped]

pytestmark = pytest.mark.slow  # the slow tier: pytest -m 'not slow' leaves it out

#: (name, width, height, text size): the tablet of the issue, and the phone at 200 %.
SIZES = (("tablet", 1180, 820, 125), ("phone", 320, 640, 200))
SIZE_IDS = [s[0] for s in SIZES]
MAY_MOVE = "The robot may still be moving. I am stopping it."


def _longest_word_question() -> dict[str, Any]:
    """The label question about the catalog's longest food word (cauliflower)."""
    shown = copy.deepcopy(SCREENS["label-question"])
    question = shown["question"]
    question["text"] = "Is this the cauliflower?"
    question["choices"][0]["text"] = "Yes, it is the cauliflower"
    question["choices"][1]["text"] = "No, it is the watermelon"
    shown["speak"] = question["text"]
    return shown


#: Every screen to check by name: (screen, hold_ms when rendered).
CHECKED: dict[str, tuple[dict[str, Any], int]] = {
    **{name: (s, 0) for name, s in SCREENS.items()},
    "longest-word-question": (_longest_word_question(), 0),
    "motion-may-move": (screen("motion", 5, motion={**MOTION, "note": MAY_MOVE}, plate=PLATE), 0),
    "stopped-in-window": (screen("question", 7, question=STOPPED, plate=PLATE), 30_000),
}

#: What the page must hold, measured in it: the page's width, STOP's lines and box, the
#: first answer's box, the words broken across lines, and the styles of the text.
MEASURE = """() => {
  const box = (el) => { const r = el.getBoundingClientRect();
    return {top: r.top, bottom: r.bottom, left: r.left, right: r.right}; };
  const stop = document.getElementById("stop");
  const label = stop && stop.querySelector(".label");
  const first = document.querySelector("#screen button.choice");
  const broken = [];
  const walker = document.createTreeWalker(document.body, NodeFilter.SHOW_TEXT);
  for (let n = walker.nextNode(); n; n = walker.nextNode()) {
    const el = n.parentElement;
    if (!el || el.closest("script, .visually-hidden")) continue;
    if (getComputedStyle(el).visibility !== "visible" || !el.getClientRects().length) continue;
    const words = /[^\\s\\u00a0\\-]+/g;
    for (let m = words.exec(n.data); m; m = words.exec(n.data)) {
      const range = document.createRange();
      range.setStart(n, m.index);
      range.setEnd(n, m.index + m[0].length);
      const rows = new Set([...range.getClientRects()].filter((r) => r.width > 0)
        .map((r) => Math.round(r.top)));
      if (rows.size > 1) broken.push(m[0]);
    }
  }
  const style = getComputedStyle(document.body);
  return {
    scroll: document.scrollingElement.scrollWidth,
    width: document.documentElement.clientWidth,
    height: window.innerHeight,
    stop: stop ? box(stop) : null,
    stopLines: label ? label.getClientRects().length : 0,
    stopLabel: label ? box(label) : null,
    stopLine: label ? parseFloat(getComputedStyle(label).lineHeight) : 0,
    first: first ? box(first) : null,
    broken,
    wrap: [style.overflowWrap, style.wordBreak, style.hyphens],
  };
}"""


@contextmanager
def sized(chromium: Browser, width: int, height: int) -> Iterator[Page]:
    """A touch screen page of ``width`` x ``height``."""
    context = chromium.new_context(viewport={"width": width, "height": height}, has_touch=True)
    try:
        yield context.new_page()
    finally:
        context.close()


def serious(page: Page) -> list[str]:
    """The ids of axe-core's serious and critical violations on the page as it is now."""
    violations = Axe().run(page).response["violations"]
    return sorted(v["id"] for v in violations if v.get("impact") in ("serious", "critical"))


def problems(found: dict[str, Any]) -> list[str]:
    """What is wrong with a measured page (see MEASURE), in words; [] when nothing."""
    wrong = []
    if found["scroll"] > found["width"]:
        wrong.append(f"scrolls sideways: {found['scroll']} px in {found['width']} px")
    stop = found["stop"]
    if stop is not None:
        label = found["stopLabel"]
        if found["stopLines"] != 1 or label["bottom"] - label["top"] > 1.6 * found["stopLine"]:
            wrong.append(f"STOP on more than one line: {label}")
        if stop["top"] < 0 or stop["bottom"] > found["height"] or stop["right"] > found["width"]:
            wrong.append(f"STOP not wholly in view: {stop}")
    first = found["first"]
    if first is not None and (first["top"] < 0 or first["bottom"] > found["height"]):
        wrong.append(f"the first answer not wholly in view: {first}")
    if found["broken"]:
        wrong.append(f"words broken inside: {found['broken']}")
    if found["wrap"] != ["normal", "normal", "manual"]:
        wrong.append(f"word breaking allowed: {found['wrap']}")
    return wrong


@pytest.mark.parametrize(("size", "width", "height", "text"), SIZES, ids=SIZE_IDS)
def test_every_screen_fits_without_breaking_a_word(
    chromium: Browser, size: str, width: int, height: int, text: int
) -> None:
    found: dict[str, list[str]] = {}
    with sized(chromium, width, height) as page:
        for name, (shown, hold_ms) in CHECKED.items():
            with FakeServer(shown, {"text_size": text}) as server:
                server.state.hold_ms = hold_ms
                page.goto(server.url)
                page.wait_for_selector("#screen", state="attached")
                wrong = problems(page.evaluate(MEASURE)) + [f"axe: {v}" for v in serious(page)]
                if shown["kind"] == "motion":
                    # The page loses its server for a moment: "Reconnecting…" over the top.
                    page.evaluate("document.body.dispatchEvent(new CustomEvent('htmx:sseError'))")
                    page.wait_for_selector("#connection", state="visible")
                    wrong += [f"reconnecting: {w}" for w in problems(page.evaluate(MEASURE))]
                    wrong += [f"reconnecting: axe: {v}" for v in serious(page)]
                if wrong:
                    found[name] = wrong
                page.goto(f"{server.url}/settings")
                wrong = problems(page.evaluate(MEASURE)) + [f"axe: {v}" for v in serious(page)]
                if wrong:
                    found["settings"] = wrong
    assert found == {}, found
