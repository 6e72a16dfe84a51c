"""Sample screens of the person's page, a renderer, and a small fake server to load them in.

The contexts follow docs of the web contract (the lead's ``views.py`` fills the same
names): every screen the person can see, the settings page and the researcher's page.
``render`` uses the Environment the server uses (autoescape, StrictUndefined), so a
template that reads a name the contract does not give fails here first.

``FakeServer`` serves the templates on loopback the way the server's routes do (page,
screen fragment, SSE stream of screens, answer, stop, heartbeat, static files) and records
every POST, so browser tests can check what the page sends without the real engine.
"""

from __future__ import annotations

import copy
import io
import queue
import threading
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from http import HTTPStatus
from http.server import BaseHTTPRequestHandler, ThreadingHTTPServer
from pathlib import Path
from typing import TYPE_CHECKING, Any
from urllib.parse import parse_qs, urlsplit

from jinja2 import Environment, FileSystemLoader, StrictUndefined, select_autoescape

from biteask.live.questions import UNREACHABLE_TEXT
from biteask.web.views import UNREACHABLE_BARE_HELP, UNREACHABLE_HELP

if TYPE_CHECKING:
    from playwright.sync_api import ViewportSize

WEB = Path(__file__).parents[1] / "src" / "biteask" / "web"
TEMPLATES = WEB / "templates"
STATIC = WEB / "static"
SID = "demo"
CSRF = "csrf-demo-token"

ENV = Environment(
    loader=FileSystemLoader(TEMPLATES),
    autoescape=select_autoescape(),
    undefined=StrictUndefined,
)


def render(template: str, context: dict[str, Any]) -> str:
    """One template rendered with ``context``, as the server renders it."""
    return ENV.get_template(template).render(**context)


#: Every icon name the templates know (choices' and controls').
ICONS = (
    *("yes", "no", "food", "skewer", "scoop", "twirl", "other"),
    *("retry", "resume", "back", "continue", "skip", "done", "stop"),
)

PERSON: dict[str, Any] = {
    "text_size": 125,
    "speech": False,
    "scan": "off",
    "dwell_s": 2.5,
    "repeat_ms": 300,
    "auto_continue": False,
    "continue_s": 10.0,
    "stop_guard_s": 3.0,
}

CONTROLS = [
    {"key": "s", "value": "skip", "text": "Skip this food", "icon": "skip"},
    {"key": "d", "value": "done", "text": "The meal is done", "icon": "done"},
    {"key": "q", "value": "stop", "text": "Stop now", "icon": "stop"},
]

#: A plate of three items, the strawberry (top right) in question.
PLATE: dict[str, Any] = {
    "image_url": None,
    "alt": "A plate with three foods; the ringed one, top right, is the one in question.",
    "where": "The ringed item, top right",
    "items": [
        {"cx": 68, "cy": 30, "r": 12, "target": True},
        {"cx": 32, "cy": 38, "r": 14, "target": False},
        {"cx": 50, "cy": 70, "r": 15, "target": False},
    ],
}


def _choices(*rows: tuple[str, str, str]) -> list[dict[str, Any]]:
    return [
        {"number": n, "text": text, "value": value, "icon": icon}
        for n, (text, value, icon) in enumerate(rows, start=1)
    ]


def _question(
    qid: str,
    kind: str,
    text: str,
    choices: list[dict[str, Any]],
    controls: list[dict[str, Any]] | None = None,
    auto_continue_s: float | None = None,
) -> dict[str, Any]:
    return {
        "id": qid,
        "kind": kind,
        "text": text,
        "choices": choices,
        "controls": CONTROLS if controls is None else controls,
        "auto_continue_s": auto_continue_s,
    }


def _spoken(question: dict[str, Any]) -> str:
    said = " ".join(f"{c['number']}: {c['text']}." for c in question["choices"])
    return f"{question['text']} {said}"


def screen(
    kind: str,
    version: int,
    *,
    question: dict[str, Any] | None = None,
    plate: dict[str, Any] | None = None,
    message: str | None = None,
    motion: dict[str, Any] | None = None,
    ended: dict[str, Any] | None = None,
    speak: str | None = None,
    unreachable: dict[str, Any] | None = None,
) -> dict[str, Any]:
    """A screen context with every key present (None where it does not apply)."""
    if speak is None:
        speak = _spoken(question) if question else (motion or ended or {}).get("text", "")
    return {
        "kind": kind,
        "version": version,
        "message": message,
        "speak": speak or message or "",
        "question": question,
        "plate": plate,
        "motion": motion,
        "unreachable": unreachable,
        "ended": ended,
    }


LABEL = _question(
    "bite-1/t-1/m1",
    "label",
    "Is this the strawberry?",
    _choices(
        ("Yes, it is the strawberry", "strawberry", "yes"),
        ("No, it is the banana", "banana", "food"),
        ("No, it is the cantaloupe", "cantaloupe", "food"),
        ("Something else", "other", "other"),
    ),
)
ACTION = _question(
    "bite-1/t-2/m2",
    "action",
    "Should I skewer, scoop or twirl the strawberry?",
    _choices(
        ("Skewer it (my choice)", "skewer", "skewer"),
        ("Scoop it", "scoop", "scoop"),
        ("Twirl it", "twirl", "twirl"),
    ),
)
CONFIRM = _question(
    "bite-1/attempt-1/confirm",
    "confirm",
    "Did I get it?",
    _choices(("Yes, you got the strawberry", "yes", "yes"), ("No, try again", "no", "no")),
)
RETRY = _question(
    "bite-2/t-1/m1/retry-1",
    "retry",
    "The model server did not answer. Nothing is lost. Try again?",
    _choices(("Try again", "retry", "retry")),
    controls=[CONTROLS[2]],
)
STOPPED = _question(
    "bite-1/attempt-1/stopped",
    "stopped",
    "Stopped. The robot is not moving.",
    _choices(
        ("Back: I choose the food and how", "back", "back"),
        ("Resume: skewer the strawberry", "resume", "resume"),
    ),
)
CONTINUE = _question(
    "bite-1/attempt-1/continue",
    "continue",
    "Got it. Ready for the next bite?",
    _choices(("Next bite", "continue", "continue")),
    auto_continue_s=10.0,
)
MOTION = {"food": "strawberry", "action": "skewer", "text": "I am going to skewer the strawberry."}
#: The robot stayed out of reach while it may move (views.py's words, web/front.py's kind).
UNREACHABLE_Q = _question(
    "bite-1/attempt-1/unreachable-1",
    "unreachable",
    UNREACHABLE_TEXT,
    _choices(("Look for the robot again", "retry", "retry")),
    controls=[{"key": "q", "value": "stop", "text": "End the meal", "icon": "stop"}],
)
UNREACHABLE = {"text": UNREACHABLE_Q["text"], "help": UNREACHABLE_HELP}
#: The same screen without its question: STOP alone (before the question, after the end).
UNREACHABLE_BARE = {"text": UNREACHABLE_Q["text"], "help": UNREACHABLE_BARE_HELP}

#: Every screen the person can see, by the name its screenshots carry.
SCREENS: dict[str, dict[str, Any]] = {
    "label-question": screen("question", 3, question=LABEL, plate=PLATE),
    "action-question": screen("question", 4, question=ACTION, plate=PLATE),
    "confirm-question": screen("question", 6, question=CONFIRM, plate=PLATE),
    "retry-question": screen("question", 9, question=RETRY),
    "stopped-question": screen("question", 7, question=STOPPED, plate=PLATE),
    "continue-question": screen("question", 8, question=CONTINUE, message=None),
    "motion": screen("motion", 5, motion=MOTION, plate=PLATE),
    "unreachable": screen("unreachable", 10, question=UNREACHABLE_Q, unreachable=UNREACHABLE),
    "working": screen("working", 2, message="Got it."),
    "ended": screen("ended", 12, ended={"text": "The meal has ended. Thank you."}),
}

PHOTO_PLATE = {**PLATE, "image_url": "/plate.png", "items": []}
#: Only for tests (the screenshots stay free of photos): a label question on a photo.
PHOTO_SCREEN = screen("question", 3, question=LABEL, plate=PHOTO_PLATE)


def urls(sid: str = SID) -> dict[str, str]:
    """The person's URLs for one session, as the contract's routes name them."""
    base = f"/s/{sid}"
    return {
        "events_url": f"{base}/events",
        "settings_url": f"{base}/settings",
        "answer_url": f"{base}/answer",
        "stop_url": f"{base}/stop",
        "heartbeat_url": f"{base}/heartbeat",
    }


def page_context(
    screen_: dict[str, Any], person: dict[str, Any] | None = None, hold_ms: int = 0
) -> dict[str, Any]:
    """The context of ``page.html`` for one screen (``hold_ms``: left of the guard window)."""
    return {
        "sid": SID,
        "csrf": CSRF,
        "person": {**PERSON, **(person or {})},
        "screen": screen_,
        "lang": "en",
        "hold_ms": hold_ms,
        **urls(),
    }


def screen_context(screen_: dict[str, Any], hold_ms: int = 0) -> dict[str, Any]:
    """The context of ``screen.html`` (the fragment; ``hold_ms``: left of the guard window)."""
    u = urls()
    return {
        "screen": screen_,
        "sid": SID,
        "csrf": CSRF,
        "answer_url": u["answer_url"],
        "stop_url": u["stop_url"],
        "hold_ms": hold_ms,
    }


def settings_context(person: dict[str, Any] | None = None) -> dict[str, Any]:
    """The context of ``settings.html``."""
    return {
        "sid": SID,
        "csrf": CSRF,
        "person": {**PERSON, **(person or {})},
        "settings_url": urls()["settings_url"],
        "back_url": f"/s/{SID}",
        # A meal run with --target-sr m1=0.64: "Ask me less" / "Ask me more" are shown.
        "asking": [
            {
                "scope": "m1",
                "target": 0.64,
                "words": "Which food it is: the robot aims for at most 36 wrong guesses in 100,"
                " and asks you when unsure.",
                "least": False,
                "most": False,
            }
        ],
        "asking_url": f"/s/{SID}/asking",
    }


ROWS: list[dict[str, Any]] = [
    {
        "seq": 14,
        "bite": 1,
        "timestep": 2,
        "module": "m2",
        "rule": "conformal",
        "epsilon": None,
        "workload": 0.38,
        "queried": False,
        "answer": "skewer",
        "reply": None,
        "candidates": [["skewer", 0.91], ["scoop", 0.06]],
        "confidences": [0.91],
        "quantities": {},
    },
    {
        "seq": 9,
        "bite": 1,
        "timestep": 1,
        "module": "m1",
        "rule": "kernel",
        "epsilon": 0.15,
        "workload": 0.42,
        "queried": True,
        "answer": "strawberry",
        "reply": "strawberry",
        "candidates": [["strawberry", 0.62], ["banana", 0.21], ["cantaloupe", 0.08]],
        "confidences": [0.62, 0.55, 0.71],
        "quantities": {"s_star": 0.31, "threshold": 0.4},
    },
]


def researcher_context() -> dict[str, Any]:
    """The context of ``researcher.html`` (two decisions, newest first: one acted on, one asked)."""
    return {
        "sid": SID,
        "lang": "en",
        "status": "question",
        "settings": {"rule_m1": "kernel", "epsilon_m1": 0.15, "rule_m2": "conformal", "seed": 0},
        "sources": {"dish": "fruit-salad"},
        "rows": ROWS,
        "events_url": f"/s/{SID}/researcher/events",
    }


def error_context() -> dict[str, Any]:
    """The context of ``error.html``."""
    return {
        "status": 409,
        "title": "That question has changed",
        "detail": "The answer was for a question no longer shown; nothing was changed.",
    }


#: Every full page to check, by name: the person's screens, then the other pages.
def pages(person: dict[str, Any] | None = None) -> dict[str, tuple[str, dict[str, Any]]]:
    """Every full page by name: ``(template, context)``."""
    found = {name: ("page.html", page_context(s, person)) for name, s in SCREENS.items()}
    found["settings"] = ("settings.html", settings_context(person))
    found["researcher"] = ("researcher.html", researcher_context())
    found["error"] = ("error.html", error_context())
    return found


def plate_png() -> bytes:
    """A small drawn plate photo (PNG) for the photo sample; made here, not copied."""
    from PIL import Image, ImageDraw

    image = Image.new("RGB", (320, 240), (60, 60, 70))
    draw = ImageDraw.Draw(image)
    draw.ellipse((40, 10, 280, 230), fill=(240, 240, 235))
    draw.ellipse((170, 50, 230, 110), fill=(200, 30, 40))
    draw.ellipse((90, 80, 150, 140), fill=(240, 220, 120))
    out = io.BytesIO()
    image.save(out, format="PNG")
    return out.getvalue()


# ---- a fake server ---------------------------------------------------------------------


@dataclass
class Post:
    """One POST the page sent: its path, form fields, headers and when (monotonic s)."""

    path: str
    form: dict[str, str]
    headers: dict[str, str]
    at: float


@dataclass
class FakeState:
    """What the fake server shows and what it was sent."""

    screen: dict[str, Any]
    person: dict[str, Any]
    posts: list[Post] = field(default_factory=list)
    #: The status answers get (409: the question had changed, as a stale tab's would).
    answer_status: int = 200
    #: What is left of the guard window after STOP when a page or screen is rendered (ms).
    hold_ms: int = 0
    #: The screen an answer leads to (default: "working", one version on).
    after_answer: Callable[[dict[str, Any], dict[str, str]], dict[str, Any]] | None = None
    listeners: list[queue.Queue[dict[str, Any]]] = field(default_factory=list)
    lock: threading.Lock = field(default_factory=threading.Lock)
    closing: threading.Event = field(default_factory=threading.Event)

    def show(self, new: dict[str, Any]) -> None:
        """Show ``new`` and push it to every open SSE stream."""
        with self.lock:
            self.screen = new
            for listener in self.listeners:
                listener.put(new)


def _next_screen(state: FakeState, form: dict[str, str]) -> dict[str, Any]:
    if state.after_answer is not None:
        return state.after_answer(state.screen, form)
    return screen("working", state.screen["version"] + 1, message="Got it.")


def sse_event(screen_: dict[str, Any]) -> bytes:
    """One SSE ``screen`` event: every line of the fragment its own ``data:`` line."""
    html = render("screen.html", screen_context(screen_))
    data = "".join(f"data: {line}\n" for line in html.split("\n"))
    return f"event: screen\nid: {screen_['version']}\n{data}\n".encode()


class _Handler(BaseHTTPRequestHandler):
    state: FakeState  # set on the subclass made per server

    def log_message(self, format: str, *args: Any) -> None:
        """Quiet: tests read the records, not a log."""

    def _send(
        self, status: int, body: bytes, ctype: str, extra: dict[str, str] | None = None
    ) -> None:
        self.send_response(status)
        self.send_header("Content-Type", ctype)
        self.send_header("Content-Length", str(len(body)))
        self.send_header("Cache-Control", "no-store")
        for k, v in (extra or {}).items():
            self.send_header(k, v)
        self.end_headers()
        self.wfile.write(body)

    def _html(self, template: str, context: dict[str, Any]) -> None:
        self._send(200, render(template, context).encode(), "text/html; charset=utf-8")

    def do_GET(self) -> None:
        path = urlsplit(self.path).path
        state = self.state
        if path.startswith("/static/"):
            file = STATIC / path.removeprefix("/static/")
            types = {".js": "text/javascript", ".css": "text/css", ".md": "text/markdown"}
            if file.is_file() and file.parent == STATIC:
                return self._send(200, file.read_bytes(), types.get(file.suffix, "text/plain"))
            return self._send(404, b"", "text/plain")
        if path == "/plate.png":
            return self._send(200, plate_png(), "image/png")
        if path == f"/s/{SID}":
            return self._html("page.html", page_context(state.screen, state.person, state.hold_ms))
        if path == f"/s/{SID}/screen":
            return self._html("screen.html", screen_context(state.screen, state.hold_ms))
        if path == f"/s/{SID}/settings":
            return self._html("settings.html", settings_context(state.person))
        if path == f"/s/{SID}/events":
            return self._stream()
        if path.startswith("/sample/") and path.removeprefix("/sample/") in pages():
            return self._html(*pages(state.person)[path.removeprefix("/sample/")])
        self._send(404, b"not here", "text/plain")

    def _stream(self) -> None:
        state = self.state
        mine: queue.Queue[dict[str, Any]] = queue.Queue()
        with state.lock:
            state.listeners.append(mine)
            current = state.screen
        self.send_response(200)
        self.send_header("Content-Type", "text/event-stream")
        self.send_header("Cache-Control", "no-store")
        self.end_headers()
        try:
            # Reconnect after 300 ms (the browser's default is seconds): tests stay quick.
            self.wfile.write(b"retry: 300\n\n" + sse_event(current))
            self.wfile.flush()
            while not state.closing.is_set():
                try:
                    self.wfile.write(sse_event(mine.get(timeout=0.1)))
                    self.wfile.flush()
                except queue.Empty:
                    continue
        except (BrokenPipeError, ConnectionResetError):
            pass
        finally:
            with state.lock:
                state.listeners.remove(mine)

    def do_POST(self) -> None:
        path = urlsplit(self.path).path
        length = int(self.headers.get("Content-Length") or 0)
        body = self.rfile.read(length).decode()
        form = {k: v[-1] for k, v in parse_qs(body, keep_blank_values=True).items()}
        headers = {k.lower(): v for k, v in self.headers.items()}
        state = self.state
        state.posts.append(Post(path, form, headers, time.monotonic()))
        if path.endswith("/heartbeat"):
            return self._send(204, b"", "text/plain")
        if path.endswith("/answer") and state.answer_status != 200:
            return self._send(state.answer_status, b'{"detail": "refused"}', "application/json")
        if path.endswith("/answer"):
            state.show(_next_screen(state, form))
        elif path.endswith("/stop"):
            state.show(screen("question", state.screen["version"] + 1, question=STOPPED))
        else:
            return self._send(404, b"", "text/plain")
        if "hx-request" in headers:
            return self._html("screen.html", screen_context(state.screen))
        self._send(HTTPStatus.SEE_OTHER, b"", "text/plain", {"Location": f"/s/{SID}"})


class FakeServer:
    """The contract's person routes on loopback, for one session ``demo``; records POSTs."""

    def __init__(self, first: dict[str, Any], person: dict[str, Any] | None = None) -> None:
        self.state = FakeState(copy.deepcopy(first), {**PERSON, **(person or {})})
        handler = type("Handler", (_Handler,), {"state": self.state})
        self.httpd = ThreadingHTTPServer(("127.0.0.1", 0), handler)
        self.httpd.daemon_threads = True
        self.thread = threading.Thread(target=self.httpd.serve_forever, daemon=True)

    @property
    def url(self) -> str:
        """The person's page."""
        host, port = self.httpd.server_address[:2]
        return f"http://{host!s}:{port}/s/{SID}"

    def posts(self, suffix: str) -> list[Post]:
        """The POSTs whose path ends with ``suffix`` (``/answer``, ``/heartbeat``…)."""
        return [p for p in list(self.state.posts) if p.path.endswith(suffix)]

    def __enter__(self) -> FakeServer:
        self.thread.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self.state.closing.set()
        self.httpd.shutdown()
        self.httpd.server_close()


CHROMIUM = "/usr/bin/chromium"
CHROMIUM_ARGS = [
    "--no-sandbox",
    "--disable-background-networking",
    "--disable-component-update",
    "--disable-sync",
]
PHONE: ViewportSize = {"width": 390, "height": 844}
LAPTOP: ViewportSize = {"width": 1366, "height": 768}
SIZES: dict[str, ViewportSize] = {"phone": PHONE, "laptop": LAPTOP}


def iter_pages() -> Iterator[tuple[str, str, dict[str, Any]]]:
    """``(name, template, context)`` for every full page."""
    for name, (template, context) in pages().items():
        yield name, template, context
