"""The person's page in a real browser: every screen accessible, every key and switch working.

Every sample of ``web_samples`` is rendered by the templates, served by the samples'
fake server (the contract's routes; it records every POST) and opened in Debian's
Chromium at phone (390×844) and laptop (1366×768) sizes. axe-core must find no serious
or critical violation; every target is at least 44×44 CSS px, each choice at least 18%
of the viewport's height; focus is visible; STOP spans the screen and is red. Then the
page's script: number keys, Escape, auto- and step-scan, repeat suppression, speech,
the heartbeat, the modality each press reports, the SSE swap and the countdown.
"""

from __future__ import annotations

import itertools
import json
import re
import statistics
import time
from collections.abc import Iterator
from html.parser import HTMLParser
from pathlib import Path
from typing import Any

import pytest

pytest.importorskip("jinja2", reason="the page's templates need jinja2 (the [live] extra)")
import web_samples as samples

pytest.importorskip("playwright.sync_api", reason="the browser tests need playwright")
pytest.importorskip("axe_playwright_python", reason="the browser tests need axe-playwright-python")
if not Path(samples.CHROMIUM).exists():
    pytest.skip(
        f"the browser tests need Debian's Chromium at {samples.CHROMIUM}", allow_module_level=True
    )

# axe-playwright-python ships no type information.
from axe_playwright_python.sync_playwright import Axe  # type: ignore[import-untyped]
from playwright.sync_api import Browser, Page, ViewportSize, sync_playwright

pytestmark = pytest.mark.slow  # the slow tier: pytest -m 'not slow' leaves it out

# ---- without a browser: the templates and the contract ----------------------------------


@pytest.mark.parametrize("name", list(samples.pages()))
def test_every_page_renders_from_the_contracts_context_alone(name: str) -> None:
    template, context = samples.pages()[name]
    html = samples.render(template, context)  # StrictUndefined: an unknown name fails here
    assert html.startswith("<!doctype html>") and '<html lang="en"' in html
    # CSP script-src 'self': no inline handler and no inline code (JSON data is not code).
    assert not re.search(r"\son[a-z]+\s*=", html), "inline event handler"
    for script in re.findall(r"<script([^>]*)>(.*?)</script>", html, re.S):
        attributes, body = script
        assert 'src="/static/' in attributes or 'type="application/json"' in attributes
        assert 'src="/static/' not in attributes or not body.strip()


@pytest.mark.parametrize("name", samples.ICONS)
def test_every_icon_name_draws_a_hidden_svg(name: str) -> None:
    html = samples.ENV.from_string('{% from "icons.html" import icon %}{{ icon(name) }}').render(
        name=name
    )
    assert html.startswith(f'<svg class="icon icon-{name}"') and 'aria-hidden="true"' in html
    assert re.search(r"<(path|rect|circle|ellipse)\b", html), f"{name} draws nothing"


def test_the_screen_fragment_follows_the_dom_contract() -> None:
    html = samples.render("screen.html", samples.screen_context(samples.SCREENS["label-question"]))
    assert html.startswith('<main id="screen"')
    assert 'data-kind="question" data-version="3" data-question="bite-1/t-1/m1"' in html
    # The robot's guess is choice 1 and comes first; every choice and control is a scan target.
    assert re.findall(r'data-choice="(\d)"', html) == ["1", "2", "3", "4"]
    assert html.index('value="strawberry"') < html.index('value="banana"')
    assert html.count("data-scan") == 4 + 3
    assert re.findall(r'data-control="(\w+)"', html) == ["skip", "done", "stop"]
    # Without JavaScript every form still posts, with the question, the CSRF token and a modality.
    assert html.count('method="post" action="/s/demo/answer"') == 2
    assert html.count('name="csrf" value="csrf-demo-token"') == 2
    motion = samples.render("screen.html", samples.screen_context(samples.SCREENS["motion"]))
    assert '<button id="stop" class="stop" type="submit" data-scan>' in motion
    assert 'action="/s/demo/stop"' in motion and motion.count("data-scan") == 1


def test_words_from_the_models_and_the_log_are_escaped_everywhere() -> None:
    # A food name, a message or a setting may come from a model or a file: it is text, never markup.
    evil = '<img src=x onerror="alert(1)"></script>'
    question = {**samples.LABEL, "text": evil, "id": evil}
    shown = samples.screen("question", 3, question=question, plate=samples.PLATE, message=evil)
    html = samples.render("page.html", samples.page_context(shown, {"scan": evil}))
    assert "<img src=x" not in html and '</script>"' not in html
    assert "&lt;img src=x onerror=&#34;alert(1)&#34;&gt;" in html
    config = re.search(r'<script type="application/json" id="config">(.*?)</script>', html, re.S)
    assert config is not None and json.loads(config.group(1))["scan"] == evil
    rows = [{**samples.ROWS[0], "answer": evil, "reply": evil}]
    assert "<img" not in samples.render("researcher_rows.html", {"rows": rows})


def test_the_countdown_is_shown_only_with_auto_continue() -> None:
    html = samples.render(
        "screen.html", samples.screen_context(samples.SCREENS["continue-question"])
    )
    # auto_continue_s 10.0 is shown as "10 seconds"; the page never answers by itself.
    assert 'data-countdown-s="10.0"' in html and '<span class="countdown-left">10</span>' in html
    label = samples.render("screen.html", samples.screen_context(samples.SCREENS["label-question"]))
    assert "countdown" not in label


class _FormReader(HTMLParser):
    """The fields a browser would send from a page's form, and each number field's limits."""

    def __init__(self) -> None:
        super().__init__()
        self.sent: dict[str, str] = {}
        self.options: dict[str, list[str]] = {}
        self.limits: dict[str, tuple[float, float]] = {}

    def handle_starttag(self, tag: str, attrs: list[tuple[str, str | None]]) -> None:
        a = {k: v or "" for k, v in attrs}
        if tag != "input" or "name" not in a:
            return
        kind, name = a.get("type", "text"), a["name"]
        if kind == "radio":
            self.options.setdefault(name, []).append(a["value"])
        if kind in ("radio", "checkbox") and "checked" not in a:
            return  # an unticked box or radio sends nothing
        self.sent[name] = a.get("value", "on")
        if kind == "number":
            self.limits[name] = (float(a["min"]), float(a["max"]))


@pytest.mark.parametrize(
    "person",
    [
        {},
        {"text_size": 200, "speech": True, "scan": "step", "dwell_s": 0.5, "repeat_ms": 2000},
        {"auto_continue": True, "continue_s": 300.0, "scan": "auto", "dwell_s": 30.0},
    ],
)
def test_the_settings_form_sends_back_the_settings_it_shows(person: dict[str, Any]) -> None:
    person_module = pytest.importorskip("biteask.web.person")
    settings = person_module.PersonSettings(**person)
    reader = _FormReader()
    reader.feed(samples.render("settings.html", samples.settings_context(settings.model_dump())))
    assert reader.sent.pop("csrf") == samples.CSRF
    # Saved unchanged, the form gives the same settings back (every field is on the form).
    assert person_module.PersonSettings.from_form(reader.sent) == settings
    # How often the robot asks is no field of this form (its own buttons post it).
    assert set(reader.sent) | {"speech", "auto_continue", "asking", "operating"} == set(
        person_module.PersonSettings.model_fields
    )
    assert reader.options["text_size"] == [str(size) for size in person_module.TEXT_SIZES]
    assert reader.options["scan"] == ["off", "auto", "step"]
    # The browser refuses what the server would refuse: the same limits as the model's.
    schema = person_module.PersonSettings.model_json_schema()["properties"]
    for name, (low, high) in reader.limits.items():
        assert (low, high) == (schema[name]["minimum"], schema[name]["maximum"]), name


# ---- the browser --------------------------------------------------------------------------


@pytest.fixture(scope="module")
def browser() -> Iterator[Browser]:
    pw = sync_playwright().start()
    chromium = pw.chromium.launch(executable_path=samples.CHROMIUM, args=samples.CHROMIUM_ARGS)
    try:
        yield chromium
    finally:
        chromium.close()
        pw.stop()


def _open(
    browser: Browser,
    server: samples.FakeServer,
    viewport: ViewportSize = samples.LAPTOP,
    path: str | None = None,
    init_script: str | None = None,
    javascript: bool = True,
) -> Page:
    context = browser.new_context(
        viewport=viewport, reduced_motion="reduce", java_script_enabled=javascript
    )
    if init_script:
        context.add_init_script(init_script)
    page = context.new_page()
    url = server.url if path is None else server.url.replace(f"/s/{samples.SID}", path)
    page.goto(url)
    page.wait_for_selector("h1")
    if javascript and path is None:
        # The stream's first event is the screen already shown: wait until it is open.
        page.wait_for_function("document.getElementById('connection').hidden === true")
    return page


def _rgb(css: str) -> tuple[float, float, float]:
    r, g, b = (float(x) for x in re.findall(r"[\d.]+", css)[:3])
    return r, g, b


def _luminance(rgb: tuple[float, float, float]) -> float:
    def channel(c: float) -> float:
        c /= 255
        return c / 12.92 if c <= 0.03928 else ((c + 0.055) / 1.055) ** 2.4

    r, g, b = (channel(c) for c in rgb)
    return 0.2126 * r + 0.7152 * g + 0.0722 * b


def contrast(a: str, b: str) -> float:
    """WCAG contrast ratio of two CSS colours: white on black is 21, a colour on itself 1."""
    la, lb = sorted((_luminance(_rgb(a)), _luminance(_rgb(b))), reverse=True)
    return (la + 0.05) / (lb + 0.05)


def test_contrast_is_computed_as_wcag_defines_it() -> None:
    # White on black: (1 + 0.05) / (0 + 0.05) = 21; #777 on white is the known 4.48.
    assert contrast("rgb(255, 255, 255)", "rgb(0, 0, 0)") == pytest.approx(21)
    assert contrast("rgb(119, 119, 119)", "rgb(255, 255, 255)") == pytest.approx(4.48, abs=0.01)


def _serious(page: Page) -> list[str]:
    results = Axe().run(page)
    violations: list[dict[str, Any]] = results.response["violations"]
    return sorted(v["id"] for v in violations if v["impact"] in ("serious", "critical"))


#: Targets on the screen: laid out and seen (the top bar during motion keeps its place unseen).
_BOXES_JS = """sel => [...document.querySelectorAll(sel)]
  .filter(e => e.getClientRects().length > 0 && getComputedStyle(e).visibility === 'visible')
  .map(e => { const r = e.getBoundingClientRect();
    return {text: e.textContent.trim().slice(0, 30), w: r.width, h: r.height}; })"""

_FOCUS_JS = """sel => [...document.querySelectorAll(sel)]
  .filter(e => e.getClientRects().length > 0 && getComputedStyle(e).visibility === 'visible')
  .map(e => { e.focus(); const s = getComputedStyle(e);
    return {text: e.textContent.trim().slice(0, 30), outline: parseFloat(s.outlineWidth) || 0,
            style: s.outlineStyle, shadow: s.boxShadow}; })"""

_STOP_JS = """() => { const e = document.getElementById('stop'); const s = getComputedStyle(e);
  return {w: e.getBoundingClientRect().width, h: e.getBoundingClientRect().height,
          vw: innerWidth, vh: innerHeight, bg: s.backgroundColor, fg: s.color,
          text: e.textContent.trim()}; }"""


@pytest.mark.parametrize("size", list(samples.SIZES))
@pytest.mark.parametrize("name", list(samples.pages()))
def test_every_page_is_accessible(browser: Browser, name: str, size: str) -> None:
    viewport = samples.SIZES[size]
    first = samples.SCREENS.get(name, samples.SCREENS["working"])
    with samples.FakeServer(first) as server:
        path = None if name in samples.SCREENS else f"/sample/{name}"
        page = _open(browser, server, viewport, path=path)
        assert _serious(page) == [], f"{name} at {size}"
        assert page.evaluate("document.documentElement.lang") == "en"
        assert page.locator("h1").count() == 1
        small = [
            b for b in page.evaluate(_BOXES_JS, "button, a[href]") if b["w"] < 44 or b["h"] < 44
        ]
        assert small == [], f"targets under 44×44 px: {small}"
        tall = 0.18 * viewport["height"]
        short = [b for b in page.evaluate(_BOXES_JS, "button.choice") if b["h"] < tall]
        assert short == [], f"choices under 18% of {viewport['height']} px: {short}"
        unseen = [
            f
            for f in page.evaluate(_FOCUS_JS, "button, a[href]")
            if not (f["outline"] >= 3 and f["style"] != "none") and f["shadow"] == "none"
        ]
        assert unseen == [], f"focus not visible on {unseen}"
        # Reflow (1.4.10): nothing wider than the screen; the researcher's table scrolls in its box.
        assert page.evaluate("document.scrollingElement.scrollWidth") <= viewport["width"]
        if name == "motion":
            stop = page.evaluate(_STOP_JS)
            assert stop["text"] == "STOP"
            assert stop["w"] >= 0.9 * stop["vw"] and stop["h"] >= 0.2 * stop["vh"]
            r, g, b = _rgb(stop["bg"])
            assert r >= 150 and g <= 60 and b <= 60, f"STOP is not red: {stop['bg']}"
            assert contrast(stop["bg"], stop["fg"]) >= 4.5
        page.context.close()


@pytest.mark.parametrize("name", [*samples.SCREENS, "settings"])
def test_the_largest_text_fits_a_phone(browser: Browser, name: str) -> None:
    # text_size 200: the root font is 32 px; the words wrap, the page does not widen.
    first = samples.SCREENS.get(name, samples.SCREENS["working"])
    with samples.FakeServer(first, {"text_size": 200}) as server:
        path = None if name in samples.SCREENS else f"/sample/{name}"
        page = _open(browser, server, samples.PHONE, path=path)
        assert page.evaluate("getComputedStyle(document.documentElement).fontSize") == "32px"
        assert page.evaluate("document.scrollingElement.scrollWidth") <= samples.PHONE["width"]
        small = [
            b for b in page.evaluate(_BOXES_JS, "button, a[href]") if b["w"] < 44 or b["h"] < 44
        ]
        assert small == []
        assert _serious(page) == []
        page.context.close()


def test_a_plate_photo_has_its_alt_text(browser: Browser) -> None:
    with samples.FakeServer(samples.PHOTO_SCREEN) as server:
        page = _open(browser, server, samples.PHONE)
        photo = page.locator("img.plate-photo")
        assert photo.get_attribute("alt") == samples.PLATE["alt"]
        assert page.evaluate("document.querySelector('img.plate-photo').naturalWidth") == 320
        assert _serious(page) == []
        page.context.close()


# ---- the page's script --------------------------------------------------------------------


def _wait_posts(server: samples.FakeServer, suffix: str, count: int, timeout_s: float = 5) -> None:
    end = time.monotonic() + timeout_s
    while len(server.posts(suffix)) < count and time.monotonic() < end:
        time.sleep(0.02)
    assert len(server.posts(suffix)) >= count, f"{count} POST {suffix} expected"


def _settled(page: Page, kind: str) -> None:
    page.wait_for_function(f"document.getElementById('screen').dataset.kind === '{kind}'")


def test_a_number_key_presses_that_choice(browser: Browser) -> None:
    with samples.FakeServer(samples.SCREENS["label-question"]) as server:
        page = _open(browser, server)
        # The robot's guess has the focus.
        assert page.evaluate("document.activeElement.dataset.choice") == "1"
        page.keyboard.press("2")
        _wait_posts(server, "/answer", 1)
        post = server.posts("/answer")[0]
        assert post.form == {
            "question": "bite-1/t-1/m1",
            "csrf": samples.CSRF,
            "modality": "keyboard",
            "value": "banana",
        }
        assert post.headers.get("hx-request") == "true"
        _settled(page, "working")
        assert page.title() == "One moment · biteask"
        page.context.close()


def test_a_pointer_press_and_a_native_key_press_say_so(browser: Browser) -> None:
    with samples.FakeServer(samples.SCREENS["action-question"]) as server:
        page = _open(browser, server)
        page.locator('[data-choice="3"]').click()
        _wait_posts(server, "/answer", 1)
        assert server.posts("/answer")[0].form["value"] == "twirl"
        assert server.posts("/answer")[0].form["modality"] == "pointer"
        page.context.close()
    with samples.FakeServer(samples.SCREENS["action-question"]) as server:
        page = _open(browser, server)
        page.keyboard.press("Tab")  # from the guess (focused) to choice 2
        page.keyboard.press("Enter")
        _wait_posts(server, "/answer", 1)
        assert server.posts("/answer")[0].form["value"] == "scoop"
        assert server.posts("/answer")[0].form["modality"] == "keyboard"
        page.context.close()


def test_escape_is_stop_in_motion_and_goes_to_stop_now_on_a_question(browser: Browser) -> None:
    with samples.FakeServer(samples.SCREENS["motion"]) as server:
        page = _open(browser, server)
        assert page.evaluate("document.activeElement.id") == "stop"
        page.keyboard.press("Escape")
        _wait_posts(server, "/stop", 1)
        assert server.posts("/stop")[0].form == {"csrf": samples.CSRF}
        # The fake server, like the real one, answers STOP with Resume / Back.
        _settled(page, "question")
        assert page.locator("h1").inner_text() == "Stopped. The robot is not moving."
        page.context.close()
    with samples.FakeServer(samples.SCREENS["label-question"]) as server:
        page = _open(browser, server)
        page.keyboard.press("Escape")
        assert page.evaluate("document.activeElement.dataset.control") == "stop"
        assert server.posts("/answer") == []  # Escape alone ends nothing on a question
        page.keyboard.press("Enter")
        _wait_posts(server, "/answer", 1)
        assert server.posts("/answer")[0].form["value"] == "stop"
        page.context.close()


# Installed before the page's own script: logs each target as it gains the highlight.
_SCAN_RECORDER = """window.scanLog = [];
  new MutationObserver(() => {
    const t = document.querySelector('#screen .scan-focus');
    const last = window.scanLog[window.scanLog.length - 1];
    const name = t ? (t.dataset.choice || t.dataset.control || t.id) : null;
    if (t && (!last || last.name !== name)) window.scanLog.push({name, at: performance.now()});
  }).observe(document, {subtree: true, attributes: true, attributeFilter: ['class']});"""

# Read the highlighted target and press the switch in one go, so the dwell cannot move it between.
_PRESS_HIGHLIGHTED = """key => { const t = document.querySelector('#screen .scan-focus');
  document.dispatchEvent(new KeyboardEvent('keydown', {key, bubbles: true}));
  return t.value; }"""


def test_auto_scan_moves_every_dwell_and_a_switch_selects(browser: Browser) -> None:
    person = {"scan": "auto", "dwell_s": 0.2, "repeat_ms": 0}
    with samples.FakeServer(samples.SCREENS["label-question"], person) as server:
        page = _open(browser, server, init_script=_SCAN_RECORDER)
        highlighted = page.locator("#screen .scan-focus")
        assert highlighted.get_attribute("aria-current") == "true"
        style = page.evaluate(
            "(() => { const s = getComputedStyle(document.querySelector('.scan-focus'));"
            " return [parseFloat(s.outlineWidth), s.backgroundColor]; })()"
        )
        assert style[0] >= 8 and style[1] == "rgb(0, 0, 0)"  # thick ring, inverted fill
        page.wait_for_timeout(1300)
        log = page.evaluate("window.scanLog")
        names = [entry["name"] for entry in log]
        # The guess first, then the 7 targets (4 choices, 3 controls) in DOM order, round.
        order = ["1", "2", "3", "4", "skip", "done", "stop"]
        assert names == [order[i % 7] for i in range(len(names))]
        gaps = [b["at"] - a["at"] for a, b in itertools.pairwise(log)]
        # Every 200 ms: never sooner (timer slack aside), and on the whole on time even
        # on a busy machine (the median; one late timer is the machine's, not the page's).
        assert len(gaps) >= 4 and min(gaps) >= 150 and 170 <= statistics.median(gaps) <= 280, gaps
        value = page.evaluate(_PRESS_HIGHLIGHTED, " ")
        _wait_posts(server, "/answer", 1)
        post = server.posts("/answer")[0]
        assert post.form["value"] == value and post.form["modality"] == "switch-auto"
        page.context.close()


def test_step_scan_space_moves_enter_selects_and_repeats_are_ignored(browser: Browser) -> None:
    person = {"scan": "step", "repeat_ms": 400}
    with samples.FakeServer(samples.SCREENS["action-question"], person) as server:
        page = _open(browser, server)
        current = page.locator("#screen .scan-focus")
        assert current.get_attribute("data-choice") == "1"
        page.wait_for_timeout(600)  # step-scan never moves by itself
        assert current.get_attribute("data-choice") == "1"
        page.keyboard.press(" ")
        assert current.get_attribute("data-choice") == "2"
        page.keyboard.press(" ")  # within 400 ms of the last press: a tremor, ignored
        assert current.get_attribute("data-choice") == "2"
        page.wait_for_timeout(450)
        page.keyboard.down(" ")
        page.keyboard.down(" ")  # a held key: the second keydown has repeat set, ignored
        page.keyboard.up(" ")
        assert current.get_attribute("data-choice") == "3"
        page.wait_for_timeout(450)
        page.keyboard.press("Enter")
        _wait_posts(server, "/answer", 1)
        page.wait_for_timeout(200)
        assert [p.form["value"] for p in server.posts("/answer")] == ["twirl"]
        assert server.posts("/answer")[0].form["modality"] == "switch-step"
        page.context.close()


def test_escape_while_scanning_highlights_stop_now(browser: Browser) -> None:
    with samples.FakeServer(samples.SCREENS["label-question"], {"scan": "step"}) as server:
        page = _open(browser, server)
        page.keyboard.press("Escape")
        current = page.locator("#screen .scan-focus")
        assert current.get_attribute("data-control") == "stop"
        assert page.evaluate("document.activeElement.dataset.control") == "stop"
        assert server.posts("/answer") == []
        page.context.close()


def test_a_refused_stale_answer_fetches_the_question_shown_now(browser: Browser) -> None:
    with samples.FakeServer(samples.SCREENS["label-question"]) as server:
        page = _open(browser, server)
        # The server moved on without this tab hearing it (its stream held back), and
        # refuses the old question's answer with 409, as the real one does.
        server.state.answer_status = 409
        with server.state.lock:
            server.state.screen = samples.SCREENS["action-question"]
        page.keyboard.press("1")
        page.wait_for_function(
            "document.getElementById('screen').dataset.question === 'bite-1/t-2/m2'"
        )
        assert len(server.posts("/answer")) == 1
        page.context.close()


def test_in_motion_any_switch_press_is_stop(browser: Browser) -> None:
    with samples.FakeServer(samples.SCREENS["motion"], {"scan": "auto"}) as server:
        page = _open(browser, server)
        assert page.locator("#screen .scan-focus").get_attribute("id") == "stop"
        page.keyboard.press("Enter")
        _wait_posts(server, "/stop", 1)
        page.context.close()


# Records what the page asks speechSynthesis to do (the real one makes no sound here).
_SPEECH_STUB = """(() => { window.spoken = []; window.cancels = 0;
  const stub = {speak: u => window.spoken.push(u.text), cancel: () => { window.cancels += 1; },
                speaking: false, pending: false, paused: false,
                getVoices: () => [], addEventListener: () => {}};
  Object.defineProperty(window, 'speechSynthesis', {value: stub, configurable: true}); })()"""


def test_speech_speaks_each_new_screen_and_stops_on_answer(browser: Browser) -> None:
    label = samples.SCREENS["label-question"]
    with samples.FakeServer(label, {"speech": True}) as server:
        page = _open(browser, server, init_script=_SPEECH_STUB)
        assert page.evaluate("window.spoken") == [label["speak"]]
        assert "Is this the strawberry?" in label["speak"]
        assert page.locator("#announce").inner_text() == label["speak"]
        cancels = page.evaluate("window.cancels")
        page.keyboard.press("1")
        _wait_posts(server, "/answer", 1)
        _settled(page, "working")
        assert page.evaluate("window.cancels") >= cancels + 1
        page.wait_for_function("window.spoken.length === 2")
        assert page.evaluate("window.spoken")[1] == "Got it."
        page.context.close()
    with samples.FakeServer(label, {"speech": False}) as server:
        page = _open(browser, server, init_script=_SPEECH_STUB)
        page.keyboard.press("1")
        _settled(page, "working")
        assert page.evaluate("[window.spoken, window.cancels]") == [[], 0]
        # The live region still says it (refilled a moment after the swap, to be re-read).
        page.wait_for_function("document.getElementById('announce').textContent === 'Got it.'")
        page.context.close()


def test_the_heartbeat_arrives_about_every_second(browser: Browser) -> None:
    with samples.FakeServer(samples.SCREENS["motion"]) as server:
        page = _open(browser, server)
        # Five beats (up to 15 s on a loaded machine), then their spacing: the median gap
        # is the page's interval; one late timer under load must not fail the test.
        deadline = time.monotonic() + 15
        while len(server.posts("/heartbeat")) < 5 and time.monotonic() < deadline:
            page.wait_for_timeout(200)
        beats = server.posts("/heartbeat")[:5]
        assert len(beats) == 5
        gaps = [b.at - a.at for a, b in itertools.pairwise(beats)]
        assert 0.8 <= statistics.median(gaps) <= 1.3, gaps
        assert min(gaps) >= 0.5, gaps  # never a burst
        assert all(b.headers.get("x-csrf-token") == samples.CSRF for b in beats)
        page.context.close()


def test_a_pushed_screen_replaces_the_old_one_and_the_same_one_is_not_reswapped(
    browser: Browser,
) -> None:
    with samples.FakeServer(samples.SCREENS["working"]) as server:
        page = _open(browser, server, init_script=_SPEECH_STUB)
        server.state.show(samples.SCREENS["confirm-question"])
        _settled(page, "question")
        assert page.title() == "Did I get it? · biteask"
        assert page.evaluate("document.activeElement.dataset.choice") == "1"
        # The same screen again (as after a reconnect) leaves focus where the person put it.
        page.keyboard.press("Tab")
        server.state.show(samples.SCREENS["confirm-question"])
        page.wait_for_timeout(300)
        assert page.evaluate("document.activeElement.dataset.choice") == "2"
        page.context.close()


# Presses the guess of the first screen swapped in, in the very moment it appears.
_PRESS_ON_ARRIVAL = """() => { window.__same_page = true;
  new MutationObserver((records, observer) => {
    const choice = document.querySelector('#screen [data-choice="1"]');
    if (!choice) return;
    observer.disconnect();
    choice.click();
  }).observe(document.getElementById('live'), {childList: true}); }"""


def test_a_press_the_moment_a_screen_arrives_goes_through_htmx(browser: Browser) -> None:
    # htmx readies a swapped-in form only when it settles; until then a press would post
    # the plain form and reload the page. The page settles at once (defaultSettleDelay 0).
    with samples.FakeServer(samples.SCREENS["working"]) as server:
        page = _open(browser, server)
        page.evaluate(_PRESS_ON_ARRIVAL)
        server.state.show(samples.SCREENS["confirm-question"])
        _wait_posts(server, "/answer", 1)
        _settled(page, "working")
        assert "hx-request" in server.posts("/answer")[0].headers
        assert page.evaluate("window.__same_page") is True  # no reload
        page.context.close()


def test_a_new_screen_starts_at_its_top(browser: Browser) -> None:
    with samples.FakeServer(samples.SCREENS["label-question"]) as server:
        page = _open(browser, server, samples.PHONE)
        page.evaluate("window.scrollTo(0, document.body.scrollHeight)")
        assert page.evaluate("window.scrollY") > 300  # down at the controls
        server.state.show(samples.SCREENS["action-question"])
        page.wait_for_function("document.getElementById('screen').dataset.version === '4'")
        page.wait_for_function("window.scrollY === 0")
        page.context.close()


def test_the_connection_notice_shows_while_the_stream_is_down(browser: Browser) -> None:
    with samples.FakeServer(samples.SCREENS["working"]) as server:
        page = _open(browser, server)
        notice = page.locator("#connection")
        assert notice.is_hidden()
        server.state.closing.set()  # every stream ends; new ones end at once
        notice.wait_for(state="visible", timeout=5000)
        assert notice.inner_text() == "Reconnecting…"
        server.state.closing.clear()
        notice.wait_for(state="hidden", timeout=10000)
        page.context.close()


def test_the_countdown_counts_down_but_never_answers(browser: Browser) -> None:
    question = {**samples.CONTINUE, "auto_continue_s": 2.0}
    first = samples.screen("question", 8, question=question)
    with samples.FakeServer(first) as server:
        page = _open(browser, server)
        left = page.locator(".countdown-left")
        assert left.inner_text() == "2"
        page.wait_for_timeout(1200)
        assert left.inner_text() == "1"
        page.wait_for_timeout(1500)
        assert left.inner_text() == "0"
        assert server.posts("/answer") == []  # the server, not the page, goes on
        page.context.close()


def test_without_javascript_the_forms_still_answer(browser: Browser) -> None:
    with samples.FakeServer(samples.SCREENS["label-question"]) as server:
        page = _open(browser, server, javascript=False)
        page.locator('[data-choice="1"]').click()
        page.wait_for_selector("text=One moment. I am working.")
        post = server.posts("/answer")[0]
        assert post.form["value"] == "strawberry" and "hx-request" not in post.headers
        page.context.close()
