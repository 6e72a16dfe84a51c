"""The server holds the guard window after STOP: an answer within it is refused (423), not acted on.

The page's script holds presses back too, but a server that trusted it would
move the robot on any late, replayed or scripted answer. On a real server
(the simulated robot moving 20 s, so STOP comes mid-motion): STOP, then Resume
at once through the JSON API and through the page's form, both refused and
neither in the log, no second robot command; once the person's window (set to
4 s here) has passed, the same Resume is taken and the robot moves again.
"""

from __future__ import annotations

import time
from collections.abc import Callable, Iterator
from typing import Any

import pytest

from biteask.live.log import SessionLog
from web_server import ServeProcess

pytestmark = pytest.mark.slow  # the slow tier: pytest -m 'not slow' leaves it out

SERVE = ("--rule-m1", "always", "--rule-m2", "always", "--motion-seconds", "20")
GUARD_S = 4.0
STOPPED = "bite-1/t-1/robot/stopped"


@pytest.fixture
def server(tmp_path_factory: pytest.TempPathFactory) -> Iterator[ServeProcess]:
    process = ServeProcess.start(tmp_path_factory.mktemp("guard"), *SERVE)
    yield process
    process.stop()


def _until(what: Callable[[], Any], timeout: float = 30.0) -> Any:
    """Poll until ``what()`` is truthy; its value."""
    deadline = time.monotonic() + timeout
    while not (value := what()):
        assert time.monotonic() < deadline, f"never: {what!r}"
        time.sleep(0.02)
    return value


def _log(server: ServeProcess, sid: str) -> SessionLog:
    return SessionLog.open(server.folder / f"{sid}.db")


def _commands(server: ServeProcess, sid: str) -> list[str]:
    with _log(server, sid) as log:
        return [str(e.key) for e in log.events("robot_command")]


def test_an_answer_within_the_window_after_stop_is_refused_and_not_applied(
    server: ServeProcess,
) -> None:
    with server.api() as api:
        csrf = api.get("/api/csrf").json()["csrf"]
        opened = api.post("/api/sessions", json={}, headers={"X-CSRF-Token": csrf}).json()
        sid, header = opened["id"], {"X-CSRF-Token": opened["csrf"]}
        form = {"text_size": "125", "scan": "off", "stop_guard_s": str(GUARD_S)}
        saved = api.post(f"/s/{sid}/settings", data={**form, "csrf": opened["csrf"]})
        assert saved.status_code == 303

        def state() -> dict[str, Any]:
            # The page's heartbeat with every look: the robot moves only while a page is there.
            assert api.post(f"/api/sessions/{sid}/heartbeat", headers=header).status_code == 204
            found: dict[str, Any] = api.get(f"/api/sessions/{sid}").json()
            return found

        def shows(about: str) -> Callable[[], bool]:
            return lambda: str((state()["question"] or {}).get("id", "")).endswith(about)

        for about in ("m1", "m2"):  # the robot's guesses: then it moves
            _until(shows(about))
            shown = state()["question"]
            answered = api.post(
                f"/api/sessions/{sid}/answer",
                json={"question": shown["id"], "value": shown["choices"][0]["value"]},
                headers=header,
            )
            assert answered.status_code == 200
        _until(lambda: state()["status"] == "motion")
        assert _commands(server, sid) == ["bite-1/t-1/robot"]

        stopped_at = time.monotonic()
        assert api.post(f"/api/sessions/{sid}/stop", headers=header).status_code == 200
        _until(shows(STOPPED))
        held = state()
        assert 0 < held["hold_s"] <= GUARD_S
        # The page's fragment says what is left of the window, so a reload holds too.
        assert 'data-hold-ms="' in api.get(f"/s/{sid}/screen").text
        resume = {"question": STOPPED, "value": "resume"}
        by_api = api.post(f"/api/sessions/{sid}/answer", json=resume, headers=header)
        by_page = api.post(f"/s/{sid}/answer", data={**resume, "csrf": opened["csrf"]})
        assert time.monotonic() - stopped_at < GUARD_S, "the answers came after the window"
        assert (by_api.status_code, by_page.status_code) == (423, 423)
        assert "after STOP" in by_api.json()["detail"]
        with _log(server, sid) as log:
            assert log.find(f"{STOPPED}/answer") is None
        assert state()["question"]["id"] == STOPPED  # still asked, nothing acted on
        assert _commands(server, sid) == ["bite-1/t-1/robot"]

        # Once the window has passed, the same Resume is the person's and is taken.
        _until(lambda: state()["hold_s"] == 0, timeout=GUARD_S + 30)
        assert time.monotonic() - stopped_at >= GUARD_S
        taken = api.post(f"/api/sessions/{sid}/answer", json=resume, headers=header)
        assert taken.status_code == 200
        _until(lambda: "bite-1/t-1/robot-2" in _commands(server, sid))
        with _log(server, sid) as log:
            (stop,) = log.events("stop_pressed")
            assert stop.data["screen"] == "motion"
            assert 0 <= stop.data["cancel_ms"] < 1000


def test_stop_answers_once_the_cancel_is_out_and_logs_the_press_after(
    server: ServeProcess,
) -> None:
    # A STOP with no motion in flight: still answered, the guard still starts, and logged.
    with server.api() as api:
        csrf = api.get("/api/csrf").json()["csrf"]
        opened = api.post("/api/sessions", json={}, headers={"X-CSRF-Token": csrf}).json()
        sid, header = opened["id"], {"X-CSRF-Token": opened["csrf"]}
        assert api.post(f"/api/sessions/{sid}/stop", headers=header).json() == {"stopped": True}
        assert api.get(f"/api/sessions/{sid}").json()["hold_s"] > 0

    def logged() -> list[Any]:
        with _log(server, sid) as log:
            return log.events("stop_pressed")

    (press,) = _until(logged)
    assert set(press.data) == {"screen", "cancel_ms", "cancel_at"}


def test_a_stop_with_a_bad_token_starts_no_window(server: ServeProcess) -> None:
    with server.api() as api:
        csrf = api.get("/api/csrf").json()["csrf"]
        opened = api.post("/api/sessions", json={}, headers={"X-CSRF-Token": csrf}).json()
        sid = opened["id"]
        refused = api.post(f"/api/sessions/{sid}/stop", headers={"X-CSRF-Token": "wrong"})
        assert refused.status_code == 403
        assert api.get(f"/api/sessions/{sid}").json()["hold_s"] == 0
