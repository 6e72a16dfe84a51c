"""Who may use ``biteask serve``, against a real server: loopback, token, CSRF, headers, options.

* Loopback (the default bind): no token, but the ``Host`` header must name
  this machine (a foreign one is DNS rebinding: 400).
* ``--host 0.0.0.0``: every request needs the token (401 without it); the
  printed URL carries it, the first page load turns it into an HttpOnly,
  SameSite=Strict cookie and redirects to the URL without it; a script may
  send ``Authorization: Bearer``. The token is kept in the folder and
  survives a restart.
* Every POST needs the session's CSRF token (403 without it, and nothing
  in the log changes); POST-only routes answer 405 to GET.
* Every response carries the Content-Security-Policy, nosniff and no-referrer.
* Bad ``biteask serve`` options are one ``error:`` line and exit code 2.
"""

from __future__ import annotations

import itertools
import re
import socket
import sqlite3
import subprocess
import sys
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import httpx
import pytest

from web_server import ServeProcess, free_port

pytestmark = pytest.mark.slow  # the slow tier: pytest -m 'not slow' leaves it out

SID = "meal-1"
#: Every step asks: the first session waits on its first question, so its log holds still.
ALWAYS = ("--rule-m1", "always", "--rule-m2", "always")
PAGES = (
    f"/s/{SID}",
    f"/s/{SID}/screen",
    f"/s/{SID}/settings",
    f"/s/{SID}/researcher",
    "/api/csrf",
    "/api/sessions",
    f"/api/sessions/{SID}",
    "/static/biteask.js",
    "/s/no-such-meal",
)
POSTS = (
    f"/s/{SID}/answer",
    f"/s/{SID}/stop",
    f"/s/{SID}/heartbeat",
    f"/s/{SID}/settings",
    "/api/sessions",
    f"/api/sessions/{SID}/answer",
    f"/api/sessions/{SID}/stop",
    f"/api/sessions/{SID}/heartbeat",
)
POST_ONLY = [p for p in POSTS if not p.endswith("/settings") and p != "/api/sessions"]
STREAMS = (f"/s/{SID}/events", f"/s/{SID}/researcher/events")


@pytest.fixture(scope="module")
def loopback(tmp_path_factory: pytest.TempPathFactory) -> Iterator[ServeProcess]:
    server = ServeProcess.start(tmp_path_factory.mktemp("loopback"), *ALWAYS)
    yield server
    server.stop()


@pytest.fixture(scope="module")
def exposed(tmp_path_factory: pytest.TempPathFactory) -> Iterator[ServeProcess]:
    server = ServeProcess.start(tmp_path_factory.mktemp("exposed"), *ALWAYS, host="0.0.0.0")
    yield server
    server.stop()


def _client(server: ServeProcess, **kwargs: object) -> httpx.Client:
    # Connect to 127.0.0.1 whatever the server binds (0.0.0.0 listens there too).
    base = f"http://127.0.0.1:{server.port}"
    return httpx.Client(base_url=base, timeout=30.0, **kwargs)  # type: ignore[arg-type]


def _token(server: ServeProcess) -> str:
    # From the whole output: a printed URL may be wrapped (see the test of the printed URL).
    found = re.findall(r"[?]token=([A-Za-z0-9_-]+)", "".join(server.output))
    assert found, server.output
    return str(found[-1])


def _log_size(folder: Path, sid: str = SID) -> tuple[int, int]:
    """(events, last seq) of a session's log, read without writing (the server holds it)."""
    uri = f"{(folder / f'{sid}.db').resolve().as_uri()}?mode=ro"
    with sqlite3.connect(uri, uri=True) as db:
        count, last = db.execute("SELECT count(*), coalesce(max(seq), 0) FROM events").fetchone()
    return int(count), int(last)


def _well_formed(question: dict[str, Any]) -> dict[str, dict[str, Any]]:
    """Each POST route's body as a page or script would send it (all but the CSRF token)."""
    answer = {"question": question["id"], "value": question["choices"][0]["value"]}
    return {
        f"/s/{SID}/answer": {**answer, "modality": "keyboard"},
        f"/s/{SID}/stop": {},
        f"/s/{SID}/heartbeat": {},
        f"/s/{SID}/settings": {"text_size": "150", "scan": "auto", "dwell_s": "2"},
        "/api/sessions": {},
        f"/api/sessions/{SID}/answer": answer,
        f"/api/sessions/{SID}/stop": {},
        f"/api/sessions/{SID}/heartbeat": {},
    }


def _wait_question(client: httpx.Client, sid: str = SID) -> dict[str, Any]:
    for _ in range(200):
        state: dict[str, Any] = client.get(f"/api/sessions/{sid}").json()
        if state["question"] is not None:
            return state
        time.sleep(0.05)
    raise AssertionError(f"{sid} shows no question after 10 s")


# ---------------------------------------------------------------- loopback ---


def _outside_address() -> str | None:
    """An address of this machine that is not loopback (None when it has none)."""
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as probe:
        try:
            probe.connect(("192.0.2.1", 9))  # TEST-NET-1: nothing is sent, a route is chosen
        except OSError:
            return None
        address = str(probe.getsockname()[0])
    return None if address.startswith("127.") or address == "0.0.0.0" else address


def test_the_default_bind_is_loopback_only(tmp_path: Path) -> None:
    port = free_port()
    command = [sys.executable, "-m", "biteask.cli", "serve", "--dir", str(tmp_path)]
    proc = subprocess.Popen(
        [*command, "--port", str(port)], stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True
    )
    try:
        assert proc.stdout is not None
        first = proc.stdout.readline()
        assert first.split() == ["person's", "page:", f"http://127.0.0.1:{port}/s/{SID}"]
        assert httpx.get(f"http://127.0.0.1:{port}/api/sessions", timeout=30).status_code == 200
        outside = _outside_address()
        if outside is not None:
            with socket.socket() as probe:
                assert probe.connect_ex((outside, port)) != 0, f"{outside}:{port} answered"
    finally:
        proc.terminate()
        proc.wait(timeout=30)


def test_loopback_needs_no_token_but_refuses_a_foreign_host(loopback: ServeProcess) -> None:
    with loopback.api() as client:
        assert client.get(f"/s/{SID}").status_code == 200
        assert client.get("/api/sessions").status_code == 200
        for host in ("evil.example", "evil.example:80", "127.0.0.1.evil.example"):
            refused = client.get(f"/s/{SID}", headers={"Host": host})
            assert refused.status_code == 400, host
        assert client.get(f"/s/{SID}", headers={"Host": "localhost"}).status_code == 200


# ----------------------------------------------------------- the token ---


def test_any_other_host_needs_the_token_on_every_route(exposed: ServeProcess) -> None:
    with _client(exposed) as client:
        for path in (*PAGES, f"/s/{SID}/image/1", "/favicon.ico", "/static/htmx.min.js"):
            assert client.get(path).status_code == 401, path
        for path in STREAMS:
            with client.stream("GET", path) as response:
                assert response.status_code == 401, path
        for path in POSTS:
            assert client.post(path).status_code == 401, path
        wrong = {"Authorization": "Bearer not-the-token"}
        assert client.get(f"/s/{SID}", headers=wrong).status_code == 401
        assert client.get(f"/s/{SID}?token=not-the-token").status_code == 401
        client.cookies.set("biteask_token", "not-the-token")
        assert client.get(f"/api/sessions/{SID}").status_code == 401


def test_the_printed_url_is_one_line_carrying_the_token(exposed: ServeProcess) -> None:
    # One whole line, to copy or to open: a URL wrapped at 80 columns opens without its token.
    # For 0.0.0.0, this machine's addresses (0.0.0.0 opens nowhere): see test_web_serve_urls.py.
    token = _token(exposed)
    assert exposed.urls[-1] == f"http://127.0.0.1:{exposed.port}/s/{SID}?token={token}"
    views = [line.split(":", 1)[1].strip() for line in exposed.output if "researcher" in line]
    assert views[-1] == f"http://127.0.0.1:{exposed.port}/s/{SID}/researcher?token={token}"


def test_the_token_in_a_page_url_becomes_a_cookie(exposed: ServeProcess) -> None:
    token = _token(exposed)
    assert len(token) >= 24
    with _client(exposed) as client:
        first = client.get(f"/s/{SID}?token={token}")
        assert first.status_code == 303
        # The token leaves the address bar at once.
        assert first.headers["location"] == f"http://127.0.0.1:{exposed.port}/s/{SID}"
        cookie = first.headers["set-cookie"].lower()
        assert cookie.startswith(f"biteask_token={token.lower()};")
        assert "httponly" in cookie and "samesite=strict" in cookie and "path=/" in cookie
        for path in PAGES[:-1]:
            assert client.get(path).status_code == 200, path
        # The page's event stream rides on the same cookie: the screen comes at once.
        with client.stream("GET", f"/s/{SID}/events") as events:
            assert events.status_code == 200
            event = list(itertools.takewhile(bool, events.iter_lines()))
            assert "event: screen" in event and any(line.startswith("data: ") for line in event)
    with _client(exposed, headers={"Authorization": f"Bearer {token}"}) as script:
        assert script.get(f"/api/sessions/{SID}").json()["id"] == SID


def test_the_token_is_kept_in_the_folder_and_survives_a_restart(tmp_path: Path) -> None:
    server = ServeProcess.start(tmp_path, *ALWAYS, host="0.0.0.0")
    try:
        token = _token(server)
        assert (tmp_path / ".token").read_text().strip() == token
        assert (tmp_path / ".token").stat().st_mode & 0o077 == 0  # its owner's only
        assert (tmp_path / ".secret").stat().st_mode & 0o077 == 0
        with _client(server) as client:
            csrf = client.get("/api/csrf", headers={"Authorization": f"Bearer {token}"}).json()
        server.stop()
        server.restart()
        assert _token(server) == token
        with _client(server, headers={"Authorization": f"Bearer {token}"}) as client:
            # The CSRF secret is kept too: a page open before the restart still works.
            assert client.get("/api/csrf").json() == csrf
    finally:
        server.stop()


# ---------------------------------------------------------------- CSRF ---


def test_every_post_needs_its_sessions_csrf_token_and_changes_nothing_without(
    loopback: ServeProcess,
) -> None:
    with loopback.api() as client:
        state = _wait_question(client)
        question = state["question"]
        before = _log_size(loopback.folder)
        # Meal 2's token is a real one, but not meal 1's.
        api_csrf = client.get("/api/csrf").json()["csrf"]
        other = client.post("/api/sessions", json={}, headers={"X-CSRF-Token": api_csrf})
        assert other.status_code == 201
        for bad in (None, "0" * 32, other.json()["csrf"], state["csrf"] + "0"):
            for path, body in _well_formed(question).items():
                headers = {} if bad is None else {"X-CSRF-Token": bad}
                if path.startswith("/api/"):
                    response = client.post(path, json=body, headers=headers)
                else:
                    form = {**body, **({} if bad is None else {"csrf": bad})}
                    response = client.post(path, data=form)
                assert response.status_code == 403, (path, bad)
        assert _log_size(loopback.folder) == before
        after = client.get(f"/api/sessions/{SID}").json()
        assert after["version"] == state["version"] and after["question"] == question
        sessions = [s["id"] for s in client.get("/api/sessions").json()["sessions"]]
        assert sessions == [SID, other.json()["id"]]  # no session opened without the token


def test_post_only_routes_refuse_get(loopback: ServeProcess) -> None:
    with loopback.api() as client:
        before = _log_size(loopback.folder)
        for path in POST_ONLY:
            response = client.get(path)
            assert response.status_code == 405, path
            assert "POST" in response.headers["allow"]
        assert _log_size(loopback.folder) == before


# ---------------------------------------------------------- the headers ---


def test_every_response_carries_the_security_headers(loopback: ServeProcess) -> None:
    csp = (
        "default-src 'self'; script-src 'self'; style-src 'self' 'unsafe-inline'; "
        "img-src 'self' data:; connect-src 'self'; frame-ancestors 'none'; base-uri 'none'; "
        "form-action 'self'"
    )
    with loopback.api() as client:
        responses = [client.get(path) for path in PAGES]
        responses += [client.post(f"/s/{SID}/answer"), client.get(f"/s/{SID}/answer")]
        assert {r.status_code for r in responses} == {200, 403, 404, 405}
        for response in responses:
            where = f"{response.request.method} {response.request.url.path}"
            assert response.headers["content-security-policy"] == csp, where
            assert response.headers["x-content-type-options"] == "nosniff", where
            assert response.headers["referrer-policy"] == "no-referrer", where
        # No CORS: a page of another origin cannot read the CSRF token.
        foreign = client.get("/api/csrf", headers={"Origin": "http://evil.example"})
        assert not any(name.startswith("access-control-") for name in foreign.headers)


# ------------------------------------------------------------- options ---


@pytest.mark.parametrize(
    ("options", "named"),
    [
        (("--port", "0"), "--port"),
        (("--port", "65536"), "--port"),
        (("--heartbeat-timeout", "0"), "--heartbeat-timeout"),
        (("--heartbeat-timeout", "-1"), "--heartbeat-timeout"),
        (("--rule-m1", "no-such-rule"), "--rule-m1"),
    ],
)
def test_bad_serve_options_are_one_error_line_and_exit_2(
    tmp_path: Path, options: tuple[str, ...], named: str
) -> None:
    command = [sys.executable, "-m", "biteask.cli", "serve", "--dir", str(tmp_path / "meals")]
    if "--port" not in options:
        command += ["--port", str(free_port())]
    done = subprocess.run(
        [*command, *options], capture_output=True, text=True, timeout=60, check=False
    )
    lines = (done.stdout + done.stderr).strip().splitlines()
    assert done.returncode == 2, lines
    assert len(lines) == 1 and lines[0].startswith(f"error: {named}"), lines
    assert "Traceback" not in done.stderr
