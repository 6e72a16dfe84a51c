"""A restarted server serves its ended meals too, opens a new one, and "accepted" means on disk."""

from __future__ import annotations

import time
from pathlib import Path

import httpx
import pytest

pytest.importorskip("fastapi")

from biteask.live.log import SessionLog
from web_server import ServeProcess

pytestmark = pytest.mark.slow  # the slow tier: pytest -m 'not slow' leaves it out

ALWAYS = ("--rule-m1", "always", "--rule-m2", "always", "--motion-seconds", "0.01")


def _eat(client: httpx.Client, folder: Path, sid: str) -> list[str]:
    """Answer every question of the meal with its first choice; the ids answered."""
    state = client.get(f"/api/sessions/{sid}").json()
    csrf = {"X-CSRF-Token": state["csrf"]}
    answered: list[str] = []
    deadline = time.monotonic() + 60
    for _ in range(2000):
        assert time.monotonic() < deadline, f"the meal did not end: {state}"
        client.post(f"/api/sessions/{sid}/heartbeat", headers=csrf)
        state = client.get(f"/api/sessions/{sid}").json()
        if state["status"] == "ended":
            return answered
        if state["status"] != "question":
            time.sleep(0.01)
            continue
        question = state["question"]
        body = {"question": question["id"], "value": question["choices"][0]["value"]}
        reply = client.post(f"/api/sessions/{sid}/answer", json=body, headers=csrf)
        assert reply.status_code == 200, reply.text
        # Accepted means committed: the answer is in the log when the reply comes.
        with SessionLog.open(folder / f"{sid}.db") as log:
            assert log.find(f"{question['id']}/answer") is not None
        answered.append(question["id"])
    raise AssertionError("the meal did not end in 2000 rounds")


def test_an_ended_meal_is_still_served_after_a_restart(tmp_path: Path) -> None:
    server = ServeProcess.start(tmp_path / "meals", *ALWAYS)
    try:
        with server.api() as client:
            answered = _eat(client, server.folder, "meal-1")
            assert answered[:2] == ["bite-1/t-1/m1", "bite-1/t-1/m2"]
        server.stop()
        server.restart()
        with server.api() as client:
            ended = client.get("/api/sessions/meal-1").json()
            assert ended["status"] == "ended"
            assert ended["message"] == "This meal has already ended (finished)."
            # Every meal of the folder had ended: the server opened a new one.
            ids = [s["id"] for s in client.get("/api/sessions").json()["sessions"]]
            assert ids == ["meal-1", "meal-2"]
            assert client.get("/s/meal-1").status_code == 200
    finally:
        server.stop()
    assert server.urls == [f"{server.base}/s/meal-1", f"{server.base}/s/meal-2"]


def test_no_new_on_an_empty_folder_serves_nothing_and_says_where(tmp_path: Path) -> None:
    server = ServeProcess.start(tmp_path / "empty", "--no-new")
    try:
        with server.api() as client:
            assert client.get("/api/sessions").json() == {"sessions": []}
    finally:
        server.stop()
    assert server.urls == []
    assert f"serving {tmp_path / 'empty'} on {server.base}\n" in server.output
