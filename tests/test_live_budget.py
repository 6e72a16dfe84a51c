"""``--question-budget`` live: once the meal's rules have asked it, a rule that would ask acts."""

from __future__ import annotations

from pathlib import Path

from typer.testing import CliRunner

from biteask.cli import app
from biteask.live.log import SessionLog


def _meal(db: Path, *extra: str) -> tuple[int, str]:
    args = ["session", "--db", str(db), "--rule-m1", "always", "--rule-m2", "always"]
    result = CliRunner().invoke(app, [*args, "--outcome", "person", *extra], input="1\n" * 300)
    return result.exit_code, result.output


def test_a_meal_asks_its_budget_and_then_acts(tmp_path: Path) -> None:
    db = tmp_path / "meal.db"
    code, output = _meal(db, "--question-budget", "3")
    assert code == 0, output
    with SessionLog.open(db) as log:
        decisions = [e.data for e in log.events("decision")]
        assert log.meta["settings"]["question_budget"] == 3.0
    # `always` wants a question at every decision: the first three are asked, none after.
    assert len(decisions) > 3
    assert [d["queried"] for d in decisions[:3]] == [True, True, True]
    assert not any(d["queried"] for d in decisions[3:])
    assert all(d["quantities"].get("budget_spent") == 1.0 for d in decisions[3:])
    assert not any("budget_spent" in d["quantities"] for d in decisions[:3])


def test_without_a_budget_the_meta_and_the_questions_are_as_before(tmp_path: Path) -> None:
    db = tmp_path / "meal.db"
    code, output = _meal(db)
    assert code == 0, output
    with SessionLog.open(db) as log:
        decisions = [e.data for e in log.events("decision")]
        assert "question_budget" not in log.meta["settings"]
    assert all(d["queried"] for d in decisions)


def test_a_budget_must_be_positive(tmp_path: Path) -> None:
    code, output = _meal(tmp_path / "meal.db", "--question-budget", "0")
    assert code == 2
    assert "--question-budget: must be > 0, got 0" in " ".join(output.split())
