"""The terminal meal from the person's side: the README's command asks, the robot's words
name the food and where it is, ``q`` is confirmed, the end of input is not a stop, and
"Which food is it?" puts the plate's own foods first."""

from __future__ import annotations

import re
import shlex
from pathlib import Path

from typer.testing import CliRunner

from biteask.cli import app
from biteask.live.log import SessionLog
from biteask.live.questions import FOODS_PER_PAGE
from live_testkit import ALWAYS

ROOT = Path(__file__).resolve().parents[1]


def _session(db: Path, dishes: Path, replies: str, *extra: str) -> tuple[int, str]:
    args = ["session", "--db", str(db), "--dishes", str(dishes), *ALWAYS, *extra]
    result = CliRunner().invoke(app, args, input=replies)
    return result.exit_code, result.output


def _readme_session_command() -> list[str]:
    """The README's first ``biteask session`` command (the one that is not ``--resume``)."""
    for line in (ROOT / "README.md").read_text("utf-8").splitlines():
        if line.startswith("biteask session ") and "--resume" not in line:
            return shlex.split(line.split("#", 1)[0])[1:]
    raise AssertionError("the README has no biteask session command")


def test_the_readmes_session_command_asks_the_person_on_the_default_seed(tmp_path: Path) -> None:
    args = _readme_session_command()
    db = tmp_path / "meal.db"
    args[args.index("--db") + 1] = str(db)
    # Answer 1 to everything ("yes", the robot's choice) until the meal ends.
    result = CliRunner().invoke(app, args, input="1\n" * 60)
    assert result.exit_code == 0, result.output
    with SessionLog.open(db) as log:
        asked = log.events("question")
        end = log.find("end")
    assert len(asked) >= 1
    assert end is not None and end.data["reason"] == "finished"


def test_the_robots_words_name_the_food_and_where_it_is(tmp_path: Path, tiny: Path) -> None:
    # Bite 1 (banana, drawn at the top): yes, the robot's action, "no" (missed); then
    # yes, yes, "yes" (got). Bite 2 (strawberry, the only item left, in the middle): 1, 1, 1.
    code, output = _session(tmp_path / "meal.db", tiny, "1\n1\n2\n1\n1\n1\n1\n1\n1\n")
    assert code == 0, output
    assert "I missed the banana at the top." in output
    assert "I got the banana at the top." in output
    assert "I got the strawberry in the middle." in output
    assert "I missed it." not in output and "Got it." not in output


def test_giving_up_and_skipping_name_the_food_and_where_it_is(tmp_path: Path, tiny: Path) -> None:
    # Bite 1 (banana, at the top): yes, the robot's action, "no" (missed), twice: given up
    # after 2 tries. Bite 2 (strawberry, in the middle): s, skipped before any attempt.
    replies = "1\n1\n2\n1\n1\n2\ns\n"
    code, output = _session(tmp_path / "meal.db", tiny, replies, "--max-timesteps", "2")
    assert code == 0, output
    assert "I could not get the banana at the top in 2 tries." in output
    assert "Skipping the food in the middle." in output
    assert "I could not get it" not in output and "Skipping this food." not in output


def test_skipping_after_a_miss_names_the_food_the_robot_went_for(
    tmp_path: Path, tiny: Path
) -> None:
    # Bite 1: yes, the robot's action, "no" (missed the banana), then s at the next question.
    code, output = _session(tmp_path / "meal.db", tiny, "1\n1\n2\ns\nd\n")
    assert code == 0, output
    assert "I missed the banana at the top." in output
    assert "Skipping the banana at the top." in output


def test_q_asks_before_it_ends_the_meal(tmp_path: Path, tiny: Path) -> None:
    db = tmp_path / "meal.db"
    # q, then Enter (go on): the same question again, answered 1; then q, y: the meal ends.
    code, output = _session(db, tiny, "q\n\n1\nq\ny\n")
    assert code == 0, output
    assert output.count("End the meal now?") == 2
    assert output.count("question bite-1/t-1/m1\n") == 2
    with SessionLog.open(db) as log:
        answers = [(a.data["question"], a.data["value"]) for a in log.events("answer")]
        end = log.find("end")
    assert answers == [("bite-1/t-1/m1", "banana"), ("bite-1/t-1/m2", "stop")]
    assert end is not None and end.data["reason"] == "stop"


def test_the_end_of_input_is_not_a_stop_and_resume_goes_on(tmp_path: Path, tiny: Path) -> None:
    db = tmp_path / "meal.db"
    code, output = _session(db, tiny, "1\n")
    assert code == 0, output
    assert "Input ended at question bite-1/t-1/m2" in output
    with SessionLog.open(db) as log:
        assert [a.data["value"] for a in log.events("answer")] == ["banana"]
        assert [e.data for e in log.events("input_ended")] == [{"question": "bite-1/t-1/m2"}]
        assert log.find("end") is None
    # --resume asks the same question and the meal goes on to its end.
    code, output = _session(db, tiny, "1\n" * 5, "--resume")
    assert code == 0, output
    assert "already ended" not in output
    assert re.findall(r"question (\S+)", output)[0] == "bite-1/t-1/m2"
    with SessionLog.open(db) as log:
        end = log.find("end")
        assert len(log.events("answer")) == 6
    assert end is not None and end.data["reason"] == "finished"


def test_which_food_lists_the_plates_foods_on_its_first_page(tmp_path: Path, tiny: Path) -> None:
    db = tmp_path / "meal.db"
    # "Is this the banana?": 3 is "Something else"; then "Which food is it?" waits.
    code, output = _session(db, tiny, "3\n")
    assert code == 0, output
    with SessionLog.open(db) as log:
        which = log.find("bite-1/t-1/m1/which")
    assert which is not None
    first_page = [c["value"] for c in which.data["choices"]][:FOODS_PER_PAGE]
    # The plate's own foods first, in the plate's order; then the catalog (strawberry,
    # oatmeal, …, where banana is the 11th and would be on page 2).
    assert first_page[:2] == ["banana", "strawberry"]
    assert first_page[2] == "oatmeal"
