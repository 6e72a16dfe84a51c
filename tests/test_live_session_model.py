"""A meal on plate images with the OpenAI-compatible backend, on a local chat-completions server.

`--backend openai:MODEL` reads the SDK's own environment (OPENAI_BASE_URL);
the server is tests/chat_server.py on 127.0.0.1, so the official SDK does
real HTTP. With "always" on both modules and the person judging each
attempt, one bite is three questions: the food, the action, "Did I get it?".
"""

from __future__ import annotations

from collections import Counter
from pathlib import Path

import pytest
from typer.testing import CliRunner

from biteask.cli import app
from biteask.live.export import export_sessions
from biteask.live.log import SessionLog
from live_testkit import ALWAYS
from openai_testkit import make_png, stub

pytestmark = pytest.mark.slow  # the slow tier: pytest -m 'not slow' leaves it out

FLAIR = Path(__file__).parents[2] / "shared" / "data" / "flair" / "images" / "dessert"


def run_meal(
    images: Path, db: Path, base_url: str, replies: str, monkeypatch: pytest.MonkeyPatch
) -> tuple[int, str]:
    monkeypatch.setenv("OPENAI_BASE_URL", base_url)
    monkeypatch.delenv("OPENAI_API_KEY", raising=False)
    args = ["session", "--backend", "openai:test-model", "--images", str(images), "--db", str(db)]
    result = CliRunner().invoke(app, [*args, *ALWAYS], input=replies)
    return result.exit_code, result.output


def test_a_meal_of_two_images_through_the_local_server(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    images = tmp_path / "plates"
    make_png(images / "a.png", color=(200, 80, 40))
    make_png(images / "b.png", color=(40, 160, 90))
    db = tmp_path / "meal.db"
    with stub() as server:
        code, output = run_meal(images, db, server.base_url, "1\n" * 6, monkeypatch)
        requests = len(server.state.requests)
    assert code == 0, output
    # Two bites, each: m1 (one request of n samples at most) and m2 — the model was asked.
    assert requests >= 4
    with SessionLog.open(db) as log:
        counts = Counter(e.kind for e in log.events())
        end = log.find("end")
    assert counts["question"] == 6 and counts["answer"] == 6
    assert counts["robot_command"] == 2 and counts["outcome"] == 2
    assert end is not None and end.data["reason"] == "finished"
    # The person's answers are the truth of a live session: exported as labels.
    out = tmp_path / "export"
    export_sessions([db], out)
    assert (out / "decisions.jsonl").read_text().count("\n") == 4
    assert (out / "labels.jsonl").read_text().count("\n") == 6


@pytest.mark.skipif(
    not FLAIR.is_dir(), reason="FLAIR images not found at ../shared (outside the workspace)"
)
def test_a_meal_on_flair_plates_through_the_local_server(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    db = tmp_path / "flair.db"
    plates = len(list(FLAIR.glob("*.png")))
    with stub() as server:
        code, output = run_meal(FLAIR, db, server.base_url, "1\n" * (3 * plates), monkeypatch)
    assert code == 0, output
    with SessionLog.open(db) as log:
        assert len(log.events("robot_command")) == plates
        assert log.find("end") is not None
