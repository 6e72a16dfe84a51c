"""``biteask export``: session logs become a decision log ``biteask metrics`` reads, and labels."""

from __future__ import annotations

import json
from pathlib import Path

import pytest
from typer.testing import CliRunner

from biteask.cli import app
from biteask.io.decision_log import read_decision_log
from live_testkit import TINY


def _meal(tmp_path: Path, name: str) -> Path:
    dishes = tmp_path / "tiny.toml"
    dishes.write_text(TINY, encoding="utf-8")
    db = tmp_path / f"{name}.db"
    args = ["session", "--db", str(db), "--dishes", str(dishes), "--outcome", "person"]
    args += ["--rule-m1", "always", "--rule-m2", "always"]
    # Bite 1: the food is right (1), the action is not the robot's choice (2),
    # got it (1). Bite 2: 1, 1, 1.
    result = CliRunner().invoke(app, args, input="1\n2\n1\n1\n1\n1\n")
    assert result.exit_code == 0, result.output
    return db


@pytest.fixture
def two_meals(tmp_path: Path) -> tuple[Path, Path]:
    return _meal(tmp_path, "alice"), _meal(tmp_path, "bob")


def test_export_writes_decisions_metrics_reads(
    tmp_path: Path, two_meals: tuple[Path, Path]
) -> None:
    out = tmp_path / "export"
    result = CliRunner().invoke(app, ["export", *map(str, two_meals), "--out", str(out)])
    assert result.exit_code == 0, result.output
    records = read_decision_log(out / "decisions.jsonl")
    # 2 sessions x 2 bites x 1 timestep x 2 modules.
    assert len(records) == 8
    assert {r.dish for r in records} == {"alice/tiny", "bob/tiny"}
    assert {(r.mode, r.split) for r in records} == {("end_to_end", "live")}
    alice = [r for r in records if r.dish == "alice/tiny"]
    # Every module asked; m1 was right both times (the person said 1, the
    # guess); m2 was wrong on bite 1 (the person chose another action).
    assert [(r.module, r.item, r.queried, r.correct) for r in alice] == [
        ("m1", 1, True, True),
        ("m2", 1, True, False),
        ("m1", 2, True, True),
        ("m2", 2, True, True),
    ]
    assert alice[1].target != alice[1].answer
    metrics = CliRunner().invoke(app, ["metrics", str(out / "decisions.jsonl")])
    assert metrics.exit_code == 0, metrics.output
    assert "live" in metrics.output


def test_export_writes_the_persons_answers_as_labels(
    tmp_path: Path, two_meals: tuple[Path, Path]
) -> None:
    out = tmp_path / "export"
    assert CliRunner().invoke(app, ["export", str(two_meals[0]), "--out", str(out)]).exit_code == 0
    lines = [json.loads(x) for x in (out / "labels.jsonl").read_text("utf-8").splitlines()]
    # 2 bites x (food, action, "Did I get it?").
    assert len(lines) == 6
    assert [line["kind"] for line in lines] == ["label", "action", "confirm"] * 2
    action = lines[1]
    assert action["module"] == "m2" and action["answer"] != action["model_answer"]
    assert action["upstream"] == lines[0]["answer"] == "banana"
    assert {line["image_id"] for line in lines} == {"tiny/step-1", "tiny/step-2"}


def test_export_bad_input_is_one_line_and_exit_2(tmp_path: Path) -> None:
    missing = CliRunner().invoke(app, ["export", str(tmp_path / "no.db"), "--out", str(tmp_path)])
    assert missing.exit_code == 2 and "no such session log" in missing.output
    junk = tmp_path / "junk.db"
    junk.write_text("not a database", encoding="utf-8")
    result = CliRunner().invoke(app, ["export", str(junk), "--out", str(tmp_path / "o")])
    assert result.exit_code == 2, result.output
    assert "junk.db" in result.output


def test_a_meal_that_ends_at_an_action_question_exports_that_timestep(tmp_path: Path) -> None:
    dishes = tmp_path / "tiny.toml"
    dishes.write_text(TINY, encoding="utf-8")
    db = tmp_path / "carol.db"
    args = ["session", "--db", str(db), "--dishes", str(dishes), "--outcome", "person"]
    args += ["--rule-m1", "always", "--rule-m2", "always"]
    # Bite 1: food, action, got it. Bite 2: the food (1), then stop (q, y) at "Should I …?".
    result = CliRunner().invoke(app, args, input="1\n1\n1\n1\nq\ny\n")
    assert result.exit_code == 0, result.output
    out = tmp_path / "export"
    assert CliRunner().invoke(app, ["export", str(db), "--out", str(out)]).exit_code == 0
    records = read_decision_log(out / "decisions.jsonl")
    # Both timesteps, both modules: 4 lines. Bite 2's m2 was asked but never answered:
    # its truth is the dish's (strawberry's action is skewer).
    assert [(r.item, r.module) for r in records] == [(1, "m1"), (1, "m2"), (2, "m1"), (2, "m2")]
    assert records[2].target == "strawberry"
    assert records[3].queried and records[3].target == "skewer"
