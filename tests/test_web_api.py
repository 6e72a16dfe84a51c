"""Every input of ``biteask serve`` checked on a real server: answers, settings, ids, sessions.

An answer names its question: one for a question that is not the one shown
now is refused (409), a value it does not offer too (422), a missing field
is a 422 naming it, and none of these changes the log. Settings out of range
are a 422 naming the field. A session id that is not one is a 404. Each
test opens its own session (``POST /api/sessions``) on one shared server
whose rules ask at every step, so a new session waits on its first question.
"""

from __future__ import annotations

import sqlite3
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import httpx
import pytest

from web_server import ServeProcess

ALWAYS = ("--rule-m1", "always", "--rule-m2", "always", "--motion-seconds", "0.05")


@pytest.fixture(scope="module")
def server(tmp_path_factory: pytest.TempPathFactory) -> Iterator[ServeProcess]:
    process = ServeProcess.start(tmp_path_factory.mktemp("api"), *ALWAYS)
    yield process
    process.stop()


@pytest.fixture
def client(server: ServeProcess) -> Iterator[httpx.Client]:
    with server.api() as api:
        yield api


def _open(client: httpx.Client, **body: Any) -> tuple[str, dict[str, str]]:
    """A new session's id and the header carrying its CSRF token."""
    api_csrf = client.get("/api/csrf").json()["csrf"]
    response = client.post("/api/sessions", json=body, headers={"X-CSRF-Token": api_csrf})
    assert response.status_code == 201, response.text
    return response.json()["id"], {"X-CSRF-Token": response.json()["csrf"]}


def _question(client: httpx.Client, sid: str, after: str | None = None) -> dict[str, Any]:
    """The question ``sid`` shows once it shows one (other than ``after``)."""
    for _ in range(400):
        state = client.get(f"/api/sessions/{sid}").json()
        question: dict[str, Any] | None = state["question"]
        if question is not None and question["id"] != after:
            return question
        time.sleep(0.025)
    raise AssertionError(f"{sid} shows no new question after 10 s")


def _answers(folder: Path, sid: str) -> list[tuple[str, str]]:
    """(question, value) of every answer in ``sid``'s log, read without writing."""
    uri = f"{(folder / f'{sid}.db').resolve().as_uri()}?mode=ro"
    with sqlite3.connect(uri, uri=True) as db:
        rows = db.execute(
            "SELECT json_extract(data, '$.question'), json_extract(data, '$.value')"
            " FROM events WHERE kind = 'answer' ORDER BY seq"
        ).fetchall()
    return [(str(q), str(v)) for q, v in rows]


def _events(folder: Path, sid: str, kind: str) -> int:
    uri = f"{(folder / f'{sid}.db').resolve().as_uri()}?mode=ro"
    with sqlite3.connect(uri, uri=True) as db:
        (count,) = db.execute("SELECT count(*) FROM events WHERE kind = ?", (kind,)).fetchone()
    return int(count)


# ------------------------------------------------------------- state ---


@pytest.mark.slow
def test_a_sessions_state_is_the_contracts(client: httpx.Client) -> None:
    sid, _ = _open(client, seed=3)
    question = _question(client, sid)
    state = client.get(f"/api/sessions/{sid}").json()
    assert set(state) >= {"id", "status", "version", "csrf", "question", "message", "motion"}
    assert (state["id"], state["status"], state["motion"]) == (sid, "question", None)
    assert question["id"] == "bite-1/t-1/m1" and question["kind"] == "label"
    # The robot's guess first, numbered from 1, "something else" last; the three controls.
    assert [c["number"] for c in question["choices"]] == list(
        range(1, len(question["choices"]) + 1)
    )
    assert question["choices"][0]["text"] == f"Yes, it is the {question['choices'][0]['value']}"
    assert question["choices"][-1]["value"] == "other"
    assert [(c["key"], c["value"]) for c in question["controls"]] == [
        ("s", "skip"),
        ("d", "done"),
        ("q", "stop"),
    ]
    listed = client.get("/api/sessions").json()["sessions"]
    assert {"id": sid, "status": "question", "url": f"/s/{sid}"}.items() <= next(
        s for s in listed if s["id"] == sid
    ).items()


# ----------------------------------------------------------- answers ---


def test_a_stale_or_doubled_answer_is_refused_and_never_applied(
    client: httpx.Client, server: ServeProcess
) -> None:
    sid, csrf = _open(client)
    first = _question(client, sid)
    url = f"/api/sessions/{sid}/answer"
    # A question that is not shown (yet): refused.
    early = client.post(url, json={"question": "bite-1/t-1/m2", "value": "scoop"}, headers=csrf)
    assert early.status_code == 409 and "bite-1/t-1/m2" in early.json()["detail"]
    guess, other = first["choices"][0]["value"], first["choices"][1]["value"]
    ok = client.post(url, json={"question": first["id"], "value": guess}, headers=csrf)
    assert (ok.status_code, ok.json()) == (200, {"accepted": True})
    # The same press again (a tremor, a second tab) with another value: refused.
    again = client.post(url, json={"question": first["id"], "value": other}, headers=csrf)
    assert again.status_code == 409
    page = client.post(
        f"/s/{sid}/answer",
        data={"question": first["id"], "value": other, "csrf": csrf["X-CSRF-Token"]},
    )
    assert page.status_code == 409 and "Already answered" in page.text
    second = _question(client, sid, after=first["id"])
    assert second["id"] == "bite-1/t-1/m2"
    assert _answers(server.folder, sid) == [(first["id"], guess)]


def test_a_value_not_offered_is_refused_and_the_question_stays(
    client: httpx.Client, server: ServeProcess
) -> None:
    sid, csrf = _open(client)
    question = _question(client, sid)
    url = f"/api/sessions/{sid}/answer"
    for value in ("pizza", "continue", "resume", "1", "STOP"):
        refused = client.post(url, json={"question": question["id"], "value": value}, headers=csrf)
        assert refused.status_code == 422, value
        assert repr(value) in refused.json()["detail"]
    bad_way = {"question": question["id"], "value": "other", "modality": "telepathy"}
    assert client.post(url, json=bad_way, headers=csrf).status_code == 422
    assert _question(client, sid)["id"] == question["id"]
    assert _answers(server.folder, sid) == []
    # A control is always offered: "skip" is accepted.
    skip = {"question": question["id"], "value": "skip"}
    assert client.post(url, json=skip, headers=csrf).status_code == 200


def test_only_the_server_answers_as_auto_continue(
    client: httpx.Client, server: ServeProcess
) -> None:
    # "auto-continue" is the server's own modality (front.py): a page or script claiming it
    # would make the log say nobody answered when someone did.
    sid, csrf = _open(client)
    question = _question(client, sid)
    claim = {"question": question["id"], "value": "other", "modality": "auto-continue"}
    api = client.post(f"/api/sessions/{sid}/answer", json=claim, headers=csrf)
    assert api.status_code == 422, api.text
    form = {**claim, "csrf": csrf["X-CSRF-Token"]}
    page = client.post(f"/s/{sid}/answer", data=form, headers={"HX-Request": "true"})
    assert page.status_code == 422, page.text
    assert _answers(server.folder, sid) == []


def test_an_answers_words_come_back_escaped(client: httpx.Client) -> None:
    sid, csrf = _open(client)
    _question(client, sid)
    form = {"question": "<script>alert(1)</script>", "value": "x", "csrf": csrf["X-CSRF-Token"]}
    page = client.post(f"/s/{sid}/answer", data=form)
    assert page.status_code == 409 and page.headers["content-type"].startswith("text/html")
    assert "<script>alert" not in page.text and "&lt;script&gt;alert(1)" in page.text


def test_a_missing_field_is_a_422_naming_it(client: httpx.Client, server: ServeProcess) -> None:
    sid, csrf = _open(client)
    question = _question(client, sid)
    token = csrf["X-CSRF-Token"]
    form = f"/s/{sid}/answer"
    no_value = client.post(form, data={"question": question["id"], "csrf": token})
    assert no_value.status_code == 422 and "value" in no_value.text
    hx = {"HX-Request": "true"}
    no_question = client.post(form, data={"value": "other", "csrf": token}, headers=hx)
    assert no_question.status_code == 422
    assert no_question.json()["detail"] == "field `question`: required"
    api = f"/api/sessions/{sid}/answer"
    missing = client.post(api, json={"question": question["id"]}, headers=csrf)
    assert missing.status_code == 422 and "`value`" in missing.json()["detail"]
    empty = client.post(api, json={"question": question["id"], "value": ""}, headers=csrf)
    assert empty.status_code == 422 and "`value`" in empty.json()["detail"]
    extra = {"question": question["id"], "value": "other", "bite": 2}
    unknown = client.post(api, json=extra, headers=csrf)
    assert unknown.status_code == 422 and "`bite`" in unknown.json()["detail"]
    assert _answers(server.folder, sid) == []


def test_a_page_answer_redirects_and_an_htmx_one_answers_204(
    client: httpx.Client, server: ServeProcess
) -> None:
    sid, csrf = _open(client)
    first = _question(client, sid)
    form = {"question": first["id"], "value": "other", "csrf": csrf["X-CSRF-Token"]}
    plain = client.post(f"/s/{sid}/answer", data={**form, "modality": "keyboard"})
    assert (plain.status_code, plain.headers["location"]) == (303, f"/s/{sid}")
    which = _question(client, sid, after=first["id"])
    assert (which["id"], which["text"]) == ("bite-1/t-1/m1/which", "Which food is it?")
    food = which["choices"][0]["value"]  # the last is "More foods" (pages of eight)
    form = {"question": which["id"], "value": food, "csrf": csrf["X-CSRF-Token"]}
    hx = client.post(f"/s/{sid}/answer", data=form, headers={"HX-Request": "true"})
    assert (hx.status_code, hx.content) == (204, b"")
    assert _question(client, sid, after=which["id"])["id"] == "bite-1/t-1/m2"
    assert _answers(server.folder, sid) == [(first["id"], "other"), (which["id"], food)]


# ---------------------------------------------------------- settings ---


@pytest.mark.parametrize(
    ("field", "value"),
    [
        ("dwell_s", "0.1"),
        ("dwell_s", "31"),
        ("text_size", "130"),
        ("repeat_ms", "2001"),
        ("continue_s", "301"),
        ("scan", "sideways"),
        ("dwell_s", "fast"),
    ],
)
def test_a_bad_setting_is_a_422_naming_the_field(
    client: httpx.Client, server: ServeProcess, field: str, value: str
) -> None:
    sid = "meal-1"
    csrf = client.get(f"/api/sessions/{sid}").json()["csrf"]
    before = _events(server.folder, sid, "person_settings")
    form = {"text_size": "150", "scan": "auto", field: value, "csrf": csrf}
    page = client.post(f"/s/{sid}/settings", data=form)
    assert page.status_code == 422 and field in page.text
    hx = client.post(f"/s/{sid}/settings", data=form, headers={"HX-Request": "true"})
    assert hx.status_code == 422 and field in hx.json()["detail"]
    assert _events(server.folder, sid, "person_settings") == before


def test_good_settings_are_kept_with_the_session(
    client: httpx.Client, server: ServeProcess
) -> None:
    sid, csrf = _open(client)
    form = {"text_size": "200", "scan": "step", "dwell_s": "30", "continue_s": "300"}
    form |= {"speech": "on", "repeat_ms": "0", "csrf": csrf["X-CSRF-Token"]}
    saved = client.post(f"/s/{sid}/settings", data=form)
    assert (saved.status_code, saved.headers["location"]) == (303, f"/s/{sid}")
    assert _events(server.folder, sid, "person_settings") == 1
    page = client.get(f"/s/{sid}/settings").text
    assert 'value="30' in page and 'value="300' in page


# ------------------------------------------------------------ ids ---


@pytest.mark.parametrize(
    "path",
    [
        "/s/meal-99",
        "/s/Meal-1",
        "/s/-meal",
        "/s/" + "a" * 41,
        "/s/meal-99/screen",
        "/s/meal-99/settings",
        "/s/meal-99/researcher",
        "/s/meal-1/image/1",
        "/api/sessions/meal-99",
        "/api/sessions/..%2F.secret",
    ],
)
def test_a_bad_session_id_or_file_is_a_404(
    client: httpx.Client, server: ServeProcess, path: str
) -> None:
    response = client.get(path)
    assert response.status_code == 404, path
    assert (server.folder / ".secret").read_text().strip() not in response.text


def test_posts_to_a_session_that_is_not_there_are_404(client: httpx.Client) -> None:
    csrf = {"X-CSRF-Token": client.get("/api/sessions/meal-1").json()["csrf"]}
    answer = {"question": "bite-1/t-1/m1", "value": "other"}
    for path in ("answer", "stop", "heartbeat"):
        body = answer if path == "answer" else None
        api = client.post(f"/api/sessions/meal-99/{path}", json=body, headers=csrf)
        assert api.status_code == 404, path
        assert client.post(f"/s/meal-99/{path}", data=answer, headers=csrf).status_code == 404


# ---------------------------------------------------- opening sessions ---


@pytest.mark.parametrize(
    ("body", "named"),
    [
        ({"dish": "no-such-dish"}, "no-such-dish"),
        ({"seed": -1}, "seed"),
        ({"rule_m1": "no-such-rule"}, "no-such-rule"),
        ({"robot": "real"}, "robot"),
        ({"epsilon_m1": "lots"}, "epsilon_m1"),
    ],
)
def test_a_session_opened_with_bad_settings_is_a_422_naming_them(
    client: httpx.Client, body: dict[str, Any], named: str
) -> None:
    before = client.get("/api/sessions").json()["sessions"]
    api_csrf = client.get("/api/csrf").json()["csrf"]
    response = client.post("/api/sessions", json=body, headers={"X-CSRF-Token": api_csrf})
    assert response.status_code == 422 and named in response.json()["detail"], response.text
    assert client.get("/api/sessions").json()["sessions"] == before
