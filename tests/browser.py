"""A real meal in a real browser: Debian's Chromium driven by Playwright against ``biteask serve``.

The browser flow tests (``test_web_browser_*.py``) share this harness:

- ``chromium`` (fixture): one headless Chromium per test module, launched from
  ``/usr/bin/chromium`` (``playwright install`` downloads a browser and cannot work
  here), with no background traffic of its own.
- ``serve`` (fixture): starts ``biteask serve`` subprocesses (``tests/web_server.py``)
  on a small two-item dish with every step asking; every server is stopped at teardown.
- ``page`` (fixture): a fresh page whose ``speechSynthesis`` is a stub that records
  ``speak(u.text)`` and ``cancel()`` into ``window.__speech``, and which notes when a
  button gains the scan highlight (``window.__scanAt``) so a switch press can be timed.
- :class:`Meal`: one session of a server, its log read through
  :meth:`biteask.live.log.SessionLog.open` while the server writes it.
- :class:`Person`: presses keys no faster than the page's repeat suppression accepts.
- :func:`shown`, :func:`wait_past`, :func:`wait_kind`: what ``#screen`` shows, and
  waiting on it (never on the clock).

A test module imports the fixtures (``chromium_fixture``, ``page_fixture``,
``serve_fixture``) and Playwright's names (``Page``, ``expect``) from here.
Importing this module skips the whole test module when Playwright or Chromium is
missing; CI (``.ci/run``) installs Chromium, so there they run.
"""

from __future__ import annotations

import re
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import pytest

pytest.importorskip("playwright.sync_api", reason="the browser tests need playwright")
CHROMIUM = Path("/usr/bin/chromium")
if not CHROMIUM.exists():
    pytest.skip(f"the browser tests need Debian's Chromium at {CHROMIUM}", allow_module_level=True)

# After the skips above, on purpose: without Playwright there is nothing to import.
from playwright.sync_api import (  # noqa: E402
    Browser,
    Locator,
    Page,
    Route,
    expect,
    sync_playwright,
)

from biteask.live.log import Event, SessionLog  # noqa: E402
from live_testkit import ALWAYS, TINY  # noqa: E402
from web_server import ServeProcess  # noqa: E402

# The test modules take Playwright's names from here, so that this module's skip comes first.
__all__ = ["Browser", "Locator", "Page", "Route", "expect"]

#: Chromium's switches: no sandbox (root in CI) and no traffic to anywhere but the server.
CHROMIUM_ARGS = (
    "--no-sandbox",
    "--disable-background-networking",
    "--disable-component-update",
    "--disable-sync",
)

#: The dish every flow eats (two items, so a meal is two bites), and every step asking
#: with the person saying whether a bite was got, so a meal's length is known.
TINY_DISH = TINY
ASK_EVERYTHING = tuple(ALWAYS)

#: Runs before the page's own scripts: the speech stub and the scan-highlight clock.
INIT_SCRIPT = """
(() => {
  window.__speech = [];
  const synth = {
    speak(u) { window.__speech.push({ call: "speak", text: String(u && u.text) }); },
    cancel() { window.__speech.push({ call: "cancel" }); },
    pause() {}, resume() {}, getVoices() { return []; },
    addEventListener() {}, removeEventListener() {},
    speaking: false, pending: false, paused: false,
  };
  Object.defineProperty(window, "speechSynthesis", { value: synth, configurable: true });
  if (typeof window.SpeechSynthesisUtterance !== "function") {
    window.SpeechSynthesisUtterance = function (text) { this.text = text; };
  }
  window.__scanAt = 0;
  new MutationObserver((records) => {
    for (const r of records) {
      const el = r.target;
      if (el.classList && el.classList.contains("scan-focus")
          && !(r.oldValue || "").split(" ").includes("scan-focus")) {
        window.__scanAt = performance.now();
      }
    }
  }).observe(document, {
    subtree: true, attributes: true, attributeFilter: ["class"], attributeOldValue: true,
  });
})();
"""

#: How long a flow waits for one screen (a server restart is the slowest step).
SCREEN_TIMEOUT_MS = 30_000


@dataclass
class Meal:
    """One session of a running server: its page's URL and its log."""

    server: ServeProcess
    sid: str

    @property
    def url(self) -> str:
        """The person's page."""
        return f"{self.server.base}/s/{self.sid}"

    @property
    def db(self) -> Path:
        """The session's log file."""
        return self.server.folder / f"{self.sid}.db"

    def events(self, kind: str | None = None) -> list[Event]:
        """The log's events so far (of ``kind``), read while the server writes."""
        with SessionLog.open(self.db) as log:
            return log.events(kind)

    def find(self, key: str) -> Event | None:
        """The event with idempotency key ``key``, if the log holds it."""
        with SessionLog.open(self.db) as log:
            return log.find(key)

    def wait_for(self, what: Callable[[], Any], timeout: float = 10.0) -> Any:
        """Poll the log until ``what()`` is truthy; its value (or an AssertionError)."""
        deadline = time.monotonic() + timeout
        while True:
            value = what()
            if value:
                return value
            if time.monotonic() > deadline:
                raise AssertionError(f"the log never satisfied {what!r}")
            time.sleep(0.05)


@dataclass(frozen=True)
class Shown:
    """What ``#screen`` shows now."""

    kind: str
    version: int
    question: str
    heading: str


def shown(page: Page) -> Shown:
    """The screen's kind, version, question id and heading."""
    data = page.eval_on_selector(
        "#screen",
        "el => [el.dataset.kind, el.dataset.version, el.dataset.question,"
        " (el.querySelector('h1') || {}).textContent || '']",
    )
    return Shown(str(data[0]), int(data[1]), str(data[2]), str(data[3]).strip())


def wait_past(page: Page, question: str, timeout: float = SCREEN_TIMEOUT_MS) -> Shown:
    """Wait until the page shows a question other than ``question``, or the end."""
    page.wait_for_function(
        """q => { const s = document.getElementById('screen');
                  return s && ((s.dataset.kind === 'question' && s.dataset.question !== q)
                               || s.dataset.kind === 'ended'); }""",
        arg=question,
        timeout=timeout,
    )
    return shown(page)


def wait_kind(page: Page, kind: str, timeout: float = SCREEN_TIMEOUT_MS) -> Shown:
    """Wait until ``#screen`` is of ``kind`` (working, question, motion, ended)."""
    page.wait_for_selector(f"#screen[data-kind={kind}]", state="attached", timeout=timeout)
    return shown(page)


def question_kind(page: Page) -> str:
    """The shown question's kind (label, action, confirm, stopped, continue, retry)."""
    found = page.eval_on_selector("#screen .layout-question", "el => el.className")
    match = re.search(r"question-([a-z]+)", str(found))
    assert match is not None, f"no question kind in {found!r}"
    return match.group(1)


def choice_values(page: Page) -> list[str]:
    """The values of the shown question's choices, in order."""
    values = page.eval_on_selector_all("#screen button.choice", "els => els.map(e => e.value)")
    return [str(v) for v in values]


class Person:
    """Presses keys on ``page`` no closer together than the page's repeat suppression allows.

    A press within ``repeat_ms`` of the last accepted one is a tremor's double press
    and the page ignores it (default 300 ms), so a person who means two presses leaves
    that long between them; so does this, and no longer. Nor does it press while the
    page holds its buttons (after STOP, and a second after a safety screen).
    """

    def __init__(self, page: Page, repeat_ms: int = 300) -> None:
        self.page = page
        self.gap_s = repeat_ms / 1000 + 0.05
        self.last = -1e9

    def press(self, key: str, *, at_once: bool = False) -> None:
        """Press ``key`` (a Playwright key name) once the repeat window has passed.

        ``at_once`` presses it now (STOP, which the page never holds back); the press
        still opens a repeat window for the next one.
        """
        wait = self.last + self.gap_s - time.monotonic()
        if wait > 0 and not at_once:
            time.sleep(wait)
        if not at_once:
            # Nor while the buttons are held (dimmed): after STOP, and for a second after
            # the robot moved or stopped, the page takes no press but STOP.
            self.page.wait_for_function("() => !document.querySelector('#screen .held')")
        self.page.keyboard.press(key)
        self.last = time.monotonic()


def answers(meal: Meal) -> dict[str, dict[str, Any]]:
    """The log's answers by question id (``answer`` events)."""
    return {str(e.data["question"]): e.data for e in meal.events("answer")}


def settings_form(page: Page, meal: Meal, **fields: str | bool) -> None:
    """Change the person's settings through the settings page's own form, then back."""
    page.goto(f"{meal.url}/settings")
    for name, value in fields.items():
        if isinstance(value, bool):
            page.set_checked(f"input[name={name}]", value)
        elif name in ("scan", "text_size"):
            page.check(f"input[name={name}][value='{value}']")
        else:
            page.fill(f"input[name={name}]", value)
    with page.expect_navigation():
        page.click("button.save")
    page.wait_for_selector("#screen", state="attached")


# The fixtures are named apart from their functions so that a test module can import
# them (``from browser import page_fixture``) without a test's argument shadowing them.
@pytest.fixture(scope="module", name="chromium")
def chromium_fixture() -> Iterator[Browser]:
    """Debian's Chromium, headless, for one test module."""
    with sync_playwright() as playwright:
        browser = playwright.chromium.launch(
            executable_path=str(CHROMIUM), args=list(CHROMIUM_ARGS), headless=True
        )
        yield browser
        browser.close()


@pytest.fixture(name="page")
def page_fixture(chromium: Browser) -> Iterator[Page]:
    """A fresh page (its own cookies) with the speech stub and the scan clock."""
    context = chromium.new_context(viewport={"width": 1024, "height": 768})
    context.add_init_script(INIT_SCRIPT)
    context.set_default_timeout(SCREEN_TIMEOUT_MS)
    yield context.new_page()
    context.close()


@pytest.fixture(name="serve")
def serve_fixture(tmp_path: Path) -> Iterator[Callable[..., Meal]]:
    """``serve(*args)`` starts a server on a fresh folder and the tiny dish; its first meal.

    ``args`` (e.g. ``--motion-seconds 5``) are added to the dish, the seed and
    :data:`ASK_EVERYTHING`. Every server is stopped (SIGINT) at teardown.
    """
    started: list[ServeProcess] = []
    dish = tmp_path / "tiny.toml"
    dish.write_text(TINY_DISH, encoding="utf-8")

    def start(*args: str) -> Meal:
        folder = tmp_path / f"meals-{len(started) + 1}"
        folder.mkdir()
        options = ("--dishes", str(dish), "--dish", "tiny", "--seed", "0", *ASK_EVERYTHING)
        server = ServeProcess.start(folder, *options, *args)
        started.append(server)
        with server.api() as api:
            sessions = api.get("/api/sessions").json()["sessions"]
        assert [s["id"] for s in sessions] == ["meal-1"], sessions
        return Meal(server, "meal-1")

    yield start
    for server in started:
        server.stop()
