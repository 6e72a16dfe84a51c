"""``biteask serve --modules FILE``: the person's page asks m3 (the bite size) after m2."""

from __future__ import annotations

import json
import sqlite3
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import httpx
import pytest

from web_server import ServeProcess

pytestmark = pytest.mark.slow  # the slow tier: pytest -m 'not slow' leaves it out

THREE = Path(__file__).resolve().parents[1] / "examples" / "three_modules.toml"
ALWAYS = ("--rule-m1", "always", "--rule-m2", "always", "--motion-seconds", "0.05")


@pytest.fixture(scope="module")
def server(tmp_path_factory: pytest.TempPathFactory) -> Iterator[ServeProcess]:
    process = ServeProcess.start(
        tmp_path_factory.mktemp("modules"), *ALWAYS, "--modules", str(THREE)
    )
    yield process
    process.stop()


def _question(client: httpx.Client, sid: str, after: str | None = None) -> dict[str, Any]:
    """The question ``sid`` shows once it shows one (other than ``after``)."""
    for _ in range(2400):
        question: dict[str, Any] | None = client.get(f"/api/sessions/{sid}").json()["question"]
        if question is not None and question["id"] != after:
            return question
        time.sleep(0.025)
    raise AssertionError(f"{sid} shows no new question after 60 s")


def _logged(folder: Path, sid: str, kind: str) -> list[str]:
    uri = f"{(folder / f'{sid}.db').resolve().as_uri()}?mode=ro"
    with sqlite3.connect(uri, uri=True) as db:
        rows = db.execute("SELECT data FROM events WHERE kind = ? ORDER BY seq", (kind,)).fetchall()
    return [str(row[0]) for row in rows]


def test_the_page_asks_m3_after_m2_and_takes_its_answer(server: ServeProcess) -> None:
    with server.api() as client:
        csrf = client.get("/api/csrf").json()["csrf"]
        opened = client.post("/api/sessions", json={}, headers={"X-CSRF-Token": csrf})
        assert opened.status_code == 201, opened.text
        sid, token = opened.json()["id"], {"X-CSRF-Token": opened.json()["csrf"]}
        url = f"/api/sessions/{sid}/answer"
        shown = None
        for expected in ("bite-1/t-1/m1", "bite-1/t-1/m2"):
            shown = _question(client, sid, after=shown["id"] if shown else None)
            assert shown["id"] == expected
            value = shown["choices"][0]["value"]
            assert client.post(
                url, json={"question": expected, "value": value}, headers=token
            ).json() == {"accepted": True}
        m3 = _question(client, sid, after="bite-1/t-1/m2")
        assert (m3["id"], m3["kind"]) == ("bite-1/t-1/m3", "action")
        assert m3["text"].endswith(": how large a bite?")
        assert sorted(c["value"] for c in m3["choices"]) == ["large", "medium", "small"]
        # A value m3 does not offer is refused; one it offers is taken.
        bad = client.post(url, json={"question": m3["id"], "value": "scoop"}, headers=token)
        assert bad.status_code == 422
        ok = client.post(url, json={"question": m3["id"], "value": "large"}, headers=token)
        assert ok.json() == {"accepted": True}
    answers = _logged(server.folder, sid, "answer")
    assert any('"bite-1/t-1/m3"' in a and '"large"' in a for a in answers)
    # The robot command (logged before the page's heartbeat lets the arm move) carries it.
    for _ in range(2400):
        commands = _logged(server.folder, sid, "robot_command")
        if commands:
            break
        time.sleep(0.025)
    assert json.loads(commands[0])["extras"] == {"m3": "large"}
