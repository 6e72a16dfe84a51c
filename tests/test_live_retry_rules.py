"""The retry rules live: a terminal session and a served meal, the question saying why.

The person says "No, try again" to "Did I get it?"; at the retry the item's
history has one failure, ``ask_at_retry`` asks, and its question begins
"I missed it once.".
"""

from __future__ import annotations

import json
import sqlite3
import time
from pathlib import Path
from typing import Any

import pytest
from typer.testing import CliRunner

from biteask.cli import app
from biteask.live.log import SessionLog
from biteask.live.questions import because, confirm_question, missed_reason
from live_testkit import missed_once
from web_server import ServeProcess

pytestmark = pytest.mark.slow  # the slow tier: pytest -m 'not slow' leaves it out
TINY = (
    'schema = "biteask.dishes/1"\n\n[[dishes]]\nname = "tiny"\nsplit = "test"\n'
    'description = "One item."\nitems = ["banana"]\n'
)


def test_the_reason_words() -> None:
    assert [missed_reason(n) for n in (0, 1, 2, 4)] == [
        "",
        "I missed it once.",
        "I missed it twice.",
        "I missed it 4 times.",
    ]
    question = confirm_question("q", "kiwi")
    assert because(question, "") is question
    assert because(question, "I missed it once.").choices == question.choices


def test_a_terminal_session_with_ask_at_retry_says_why_it_asks(tmp_path: Path) -> None:
    dishes = tmp_path / "tiny.toml"
    dishes.write_text(TINY, encoding="utf-8")
    db = tmp_path / "s.db"
    args = ["session", "--db", str(db), "--dishes", str(dishes), "--rule-m1", "ask_at_retry"]
    args += ["--rule-m2", "rule_2+retry", "--outcome", "person"]
    # t-1: nobody asks (first attempt; Rule 2 at this G and w acts, as the log shows), the
    # person says "2": missed. t-2: m1 asks ("1": yes, the banana), m2 asks ("1": my
    # choice), then "1": got it.
    done = CliRunner().invoke(app, args, input="2\n1\n1\n1\n1\n")
    assert done.exit_code == 0, done.output
    with SessionLog.open(db) as log:
        decided = {e.key: e.data for e in log.events("decision")}
        asked = [e.data for e in log.events("question")]
    assert decided["bite-1/t-1/m1/decision"]["queried"] is False
    assert decided["bite-1/t-2/m1/decision"]["queried"] is True
    assert decided["bite-1/t-2/m2/decision"]["queried"] is True  # every retry asks
    assert decided["bite-1/t-2/m2/decision"]["quantities"]["retry"] == 1.0
    texts = {q["id"]: q["text"] for q in asked}
    assert texts["bite-1/t-2/m1"] == "I missed it once. Is this the banana?"
    assert texts["bite-1/t-2/m2"].startswith("I missed it once. Should I ")
    assert "I missed it once." in done.output


def _question(client: Any, sid: str, token: dict[str, str], after: str | None) -> dict[str, Any]:
    """The next question, the page's heartbeat sent meanwhile (the robot moves only then)."""
    for _ in range(1600):
        client.post(f"/api/sessions/{sid}/heartbeat", headers=token)
        state = client.get(f"/api/sessions/{sid}").json()
        question: dict[str, Any] | None = state["question"]
        if question is not None and question["id"] != after:
            return question
        time.sleep(0.025)
    raise AssertionError(f"{sid} shows no new question after 40 s")


def _served_meal(tmp_path: Path, rule: str, tiny: bool = True) -> tuple[list[dict[str, Any]], Path]:
    """A served meal's first bite (of one banana with ``tiny``, else the default dishes,
    whose calibration dishes a fitted rule needs): "no" to the first "Did I get it?",
    then each question's first choice until "yes"; the questions seen and the log."""
    dishes = tmp_path / "tiny.toml"
    dishes.write_text(TINY, encoding="utf-8")
    server = ServeProcess.start(
        tmp_path / "serve",
        *(("--dishes", str(dishes)) if tiny else ()),
        *("--rule-m1", rule, "--rule-m2", rule),
        *("--outcome", "person", "--motion-seconds", "0.05"),
    )
    try:
        with server.api() as client:
            csrf = client.get("/api/csrf").json()["csrf"]
            opened = client.post("/api/sessions", json={}, headers={"X-CSRF-Token": csrf})
            assert opened.status_code == 201, opened.text
            sid, token = opened.json()["id"], {"X-CSRF-Token": opened.json()["csrf"]}
            url = f"/api/sessions/{sid}/answer"
            seen: list[dict[str, Any]] = []
            last = None
            for _ in range(8):
                question = _question(client, sid, token, last)
                seen.append(question)
                last = question["id"]
                confirm = question["text"].endswith("Did I get it?")
                value = "no" if confirm and len(seen) == 1 else question["choices"][0]["value"]
                answer = {"question": question["id"], "value": value}
                assert client.post(url, json=answer, headers=token).status_code == 200
                if confirm and value == "yes":
                    break
    finally:
        server.stop()
    return seen, server.folder / f"{sid}.db"


def _decisions(path: Path) -> list[tuple[str, dict[str, Any]]]:
    uri = f"{path.resolve().as_uri()}?mode=ro"
    with sqlite3.connect(uri, uri=True) as db:
        rows = db.execute(
            "SELECT key, data FROM events WHERE kind = 'decision' ORDER BY seq"
        ).fetchall()
    return [(key, json.loads(data)) for key, data in rows]


def test_a_served_meal_with_the_retry_rules(tmp_path: Path) -> None:
    seen, log = _served_meal(tmp_path, "ask_at_retry")
    # Pace questions ("Ready for me to try again?") left out.
    texts = [q["text"] for q in seen if not q["text"].startswith("Ready")]
    assert texts[0] == "Did I get it?"
    assert texts[1] == "I missed it once. Is this the banana?"
    assert texts[2].startswith("I missed it once. Should I ")
    assert [(k, bool(d["queried"])) for k, d in _decisions(log)][:4] == [
        ("bite-1/t-1/m1/decision", False),
        ("bite-1/t-1/m2/decision", False),
        ("bite-1/t-2/m1/decision", True),
        ("bite-1/t-2/m2/decision", True),
    ]


@pytest.mark.parametrize("rule", ["expected_cost_bite", "expected_cost_bite_batch"])
def test_a_served_meal_decides_expected_cost_bite_in_turn(tmp_path: Path, rule: str) -> None:
    _, log = _served_meal(tmp_path, rule, tiny=False)
    decided = dict(_decisions(log))
    assert {"bite-1/t-1/m1/decision", "bite-1/t-2/m2/decision"} <= set(decided)
    for key, data in decided.items():
        q = data["quantities"]
        if key.endswith("/m1/decision"):
            # m1's turn holds the bite's plan; it asks iff the plan asks m1.
            assert {"J", "option", "p_wrong_m2"} <= set(q)
            assert data["queried"] == (q["option"] in (1.0, 3.0))
        else:
            # m2's turn: what asking it saves against the cost of a question.
            assert {"gain", "p_wrong_m1"} <= set(q)
            assert data["queried"] == (q["gain"] > q["cost_ask"])


def test_expected_cost_is_fitted_and_asks_at_the_retry_in_a_session(tmp_path: Path) -> None:
    decided = missed_once(tmp_path, "expected_cost")
    first, retry = decided["bite-1/t-1/m1/decision"], decided["bite-1/t-2/m1/decision"]
    for d in (first, retry):
        q = d["quantities"]
        assert d["queried"] == (q["p_wrong"] > q["cost_ask"])
    # After the miss the persistence prior (0.8) puts p above any cost_ask at cost_ratio 0.2.
    assert retry["quantities"]["p_wrong"] >= 0.8 and retry["queried"] is True
