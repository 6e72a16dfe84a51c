"""When "Reconnecting…" goes, in Chromium, with the test deciding when the stream's events come.

The page hides the notice at the new event stream's first screen, not at its ``open``:
until that screen has come, the screen shown is the last server's, and a restarted
server that has not asked again refuses a press on it (409). A real restart only hits
that moment under load (``test_web_browser_restart.py``); here the page's
``EventSource`` is a wrapper around the real one (:data:`GATED_STREAMS`) that holds
every event of each stream after the first until the test lets it through, so the
moment between ``open`` and the first screen is as long as the test wants. The page,
its scripts and the stream are the real server's (``biteask serve``).
"""

from __future__ import annotations

from collections.abc import Callable

import pytest

from browser import (
    Meal,
    Page,
    chromium_fixture,  # noqa: F401  (a fixture)
    expect,
    page_fixture,  # noqa: F401  (a fixture)
    serve_fixture,  # noqa: F401  (a fixture)
    shown,
    wait_kind,
)

pytestmark = pytest.mark.slow  # the slow tier: pytest -m 'not slow' leaves it out

#: Runs before the page's scripts: ``window.EventSource`` becomes a wrapper of the real
#: one. The page's first stream passes every event on as it comes; every later stream
#: (htmx's sse extension makes a new one after an error that closed the last) holds its
#: events, in order, in ``held`` until ``window.__streams.release()`` delivers the next.
#: ``window.__streams.drop()`` closes the current stream as a dead server would: its
#: ``error`` with ``readyState`` CLOSED, which is what makes the extension reconnect.
#: Each event is dispatched synchronously, so when ``release()`` returns, the page's
#: handlers of that event have run.
GATED_STREAMS = """
(() => {
  const Real = window.EventSource;
  const all = [];
  class GatedStream extends EventTarget {
    constructor(url, init) {
      super();
      this.url = String(url);
      this.withCredentials = Boolean(init && init.withCredentials);
      this.readyState = GatedStream.CONNECTING;
      this.onopen = null;
      this.onmessage = null;
      this.onerror = null;
      this.gated = all.length > 0;
      this.held = [];
      this.delivered = [];
      this.types = new Set();
      this.real = new Real(url, init);
      this.real.onopen = () => this.arrive({ type: "open" });
      this.real.onerror = () =>
        this.arrive({ type: "error", closed: this.real.readyState === Real.CLOSED });
      this.forward("message");
      all.push(this);
    }
    // A named event (the page's "screen") is taken from the real stream once asked for.
    forward(type) {
      if (this.types.has(type)) return;
      this.types.add(type);
      this.real.addEventListener(type, (e) =>
        this.arrive({ type, data: e.data, lastEventId: e.lastEventId }));
    }
    addEventListener(type, listener, options) {
      if (type !== "open" && type !== "error") this.forward(type);
      super.addEventListener(type, listener, options);
    }
    arrive(item) {
      if (this.gated) this.held.push(item);
      else this.deliver(item);
    }
    deliver(item) {
      let event;
      if (item.type === "open") {
        this.readyState = GatedStream.OPEN;
        event = new Event("open");
      } else if (item.type === "error") {
        if (item.closed) this.readyState = GatedStream.CLOSED;
        event = new Event("error");
      } else {
        event = new MessageEvent(item.type, { data: item.data, lastEventId: item.lastEventId });
      }
      this.delivered.push(item.type);
      const handler = this["on" + item.type];
      if (typeof handler === "function") handler.call(this, event);
      this.dispatchEvent(event);
    }
    close() {
      this.readyState = GatedStream.CLOSED;
      this.real.close();
    }
  }
  GatedStream.CONNECTING = 0;
  GatedStream.OPEN = 1;
  GatedStream.CLOSED = 2;
  window.EventSource = GatedStream;
  window.__streams = {
    all,
    current: () => all[all.length - 1],
    drop() {
      const stream = all[all.length - 1];
      stream.close();
      stream.deliver({ type: "error", closed: true });
    },
    // The next held event of the newest stream, delivered now; its type (null: none held).
    release() {
      const stream = all[all.length - 1];
      const item = stream.held.shift();
      if (!item) return null;
      stream.deliver(item);
      return item.type;
    },
  };
})();
"""

#: Where each button of the screen is drawn: [value, left, top, right, bottom].
BOXES = """() => [...document.querySelectorAll('#screen button')].map(b => {
  const r = b.getBoundingClientRect();
  return [b.value, r.left, r.top, r.right, r.bottom];
})"""


def notice_shown(page: Page) -> bool:
    """Whether "Reconnecting…" is visible now (no waiting: the handlers ran already)."""
    return page.locator("#connection").is_visible()


def test_reconnecting_stays_after_the_new_streams_open_until_its_first_screen(
    page: Page, serve: Callable[..., Meal]
) -> None:
    meal = serve()
    page.add_init_script(GATED_STREAMS)
    page.goto(meal.url)
    before = wait_kind(page, "question")
    # The first stream is connected: it has opened and sent the server's screen.
    page.wait_for_function(
        "() => window.__streams.all.length === 1"
        " && window.__streams.all[0].delivered.includes('screen')"
    )
    assert not notice_shown(page)
    boxes = page.evaluate(BOXES)
    assert boxes, "the question has buttons"

    # The stream drops: the notice comes at once, over the page, and no button moves.
    page.evaluate("window.__streams.drop()")
    assert notice_shown(page)
    expect(page.locator("#connection")).to_have_text("Reconnecting…")
    assert page.evaluate(BOXES) == boxes

    # The extension makes a new stream; the server has opened it and sent its screen,
    # and both wait in the wrapper.
    page.wait_for_function(
        "() => window.__streams.all.length === 2"
        " && window.__streams.current().held.some(e => e.type === 'screen')"
    )
    assert page.evaluate("window.__streams.current().held[0].type") == "open"

    # Only the open: the screen shown is still the last stream's, so the notice stays.
    assert page.evaluate("window.__streams.release()") == "open"
    assert page.evaluate("window.__streams.current().readyState") == 1
    assert notice_shown(page), '"Reconnecting…" went at the open, before the first screen'
    assert page.evaluate(BOXES) == boxes

    # The new stream's first screen: connected again, the notice goes.
    assert page.evaluate("window.__streams.release()") == "screen"
    assert not notice_shown(page)
    # It was the question already shown, so it is not swapped and nothing moved.
    again = shown(page)
    assert (again.question, again.heading) == (before.question, before.heading)
    assert page.evaluate(BOXES) == boxes
