"""A whole meal through the terminal front end (stdin), the questions' words, and bad input."""

from __future__ import annotations

import asyncio
from collections import Counter
from collections.abc import Iterator
from pathlib import Path

import pytest
from typer.testing import CliRunner

from biteask.backends.base import Answer, Backend, Query
from biteask.cli import app
from biteask.errors import BiteaskInputError
from biteask.live.log import SessionLog
from biteask.live.questions import (
    Question,
    Reply,
    action_question,
    confirm_question,
    label_question,
    parse_reply,
)
from biteask.live.session import Session
from biteask.live.session_data import SessionSettings, check_image, folder_bites
from biteask.live.session_setup import SessionSources, open_session
from biteask.robot.simulated import SimulatedRobot
from live_testkit import ALWAYS


def run_session(db: Path, dishes: Path, replies: str, *extra: str) -> tuple[int, str]:
    args = ["session", "--db", str(db), "--dishes", str(dishes), *ALWAYS, *extra]
    result = CliRunner().invoke(app, args, input=replies)
    return result.exit_code, result.output


def kinds(db: Path) -> Counter[str]:
    with SessionLog.open(db) as log:
        return Counter(e.kind for e in log.events())


# ------------------------------------------------------------- questions ---


def test_food_question_puts_the_guess_first_then_the_plate_then_something_else() -> None:
    q = label_question("bite-1/t-1/m1", "banana", ("strawberry", "banana", "kiwi"))
    assert q.text == "Is this the banana?"
    assert [c.value for c in q.choices] == ["banana", "strawberry", "kiwi", "other"]


def test_action_question_puts_the_robots_choice_first() -> None:
    q = action_question("x", "soup", "scoop", ("skewer", "scoop", "twirl"))
    assert q.text == "Should I scoop, skewer or twirl the soup?"
    assert [c.value for c in q.choices] == ["scoop", "skewer", "twirl"]
    assert q.choices[0].text == "Scoop it (my choice)"


def test_replies_are_numbers_or_controls_and_anything_else_is_unknown() -> None:
    q = confirm_question("x", "kiwi")
    assert q.text == "Did I get it?"
    assert [parse_reply(q, t) for t in ("1", "2", "s", "D", "q")] == [
        "yes",
        "no",
        "skip",
        "done",
        "stop",
    ]
    assert [parse_reply(q, t) for t in ("0", "3", "yes", "")] == [None, None, None, None]


# ---------------------------------------------------------- a whole meal ---


def test_a_meal_of_two_bites_runs_end_to_end_on_stdin(tmp_path: Path, tiny: Path) -> None:
    db = tmp_path / "meal.db"
    # Per bite, with "always" on both modules and the person judging the
    # outcome: the food question, the action question, "Did I get it?".
    # Answering 1 (yes / the robot's choice / got it) to all: 2 bites x 3 = 6.
    code, output = run_session(db, tiny, "1\n" * 6)
    assert code == 0, output
    assert "Is this the banana?" in output and "Is this the strawberry?" in output
    assert output.count("Did I get it?") == 2
    counts = kinds(db)
    assert counts["question"] == 6 and counts["answer"] == 6
    assert counts["decision"] == 4 and counts["model"] == 4
    assert counts["robot_command"] == 2 and counts["robot_outcome"] == 2
    assert counts["outcome"] == 2 and counts["stop"] == 1
    with SessionLog.open(db) as log:
        end = log.find("end")
        assert end is not None and end.data == {"reason": "finished", "questions": 6}
        answers = log.events("answer")
        assert {a.data["modality"] for a in answers} == {"stdin"}
        # Every decision is on disk before the robot command of its timestep.
        command = log.find("bite-1/t-1/robot")
        decision = log.find("bite-1/t-1/m2/decision")
        assert command is not None and decision is not None and decision.seq < command.seq


def test_an_unknown_answer_is_asked_again_and_not_logged(tmp_path: Path, tiny: Path) -> None:
    db = tmp_path / "meal.db"
    code, output = run_session(db, tiny, "yes please\n9\n" + "1\n" * 6)
    assert code == 0, output
    assert "I did not understand 'yes please'" in output
    assert "I did not understand '9'" in output
    assert kinds(db)["answer"] == 6


def test_stop_skip_and_done(tmp_path: Path, tiny: Path) -> None:
    # Skip the first food at its food question, then say the meal is done.
    db = tmp_path / "skip.db"
    code, output = run_session(db, tiny, "s\nd\n")
    assert code == 0, output
    with SessionLog.open(db) as log:
        assert log.find("bite-1/skip") is not None
        end = log.find("end")
        assert end is not None and end.data["reason"] == "done"
        assert log.events("robot_command") == []
    # The end of stdin is not an answer (nothing lost; --resume goes on: see
    # tests/test_live_terminal_meal.py).
    db = tmp_path / "eof.db"
    code, _ = run_session(db, tiny, "1\n")
    assert code == 0
    assert kinds(db)["answer"] == 1 and kinds(db)["input_ended"] == 1


# ------------------------------------------------------------- bad input ---


@pytest.mark.parametrize(
    ("extra", "message"),
    [
        (["--rule-m1", "rule_9"], "--rule-m1: unknown rule 'rule_9'"),
        (["--dish", "soup"], "--dish: no dish 'soup'"),
        (["--n-batch", "0"], "--n-batch: must be >= 1"),
        (["--outcome", "robot-or-not"], "--outcome: must be robot or person"),
        (["--images", "nowhere"], "--images: the simulator answers only about its dishes"),
    ],
)
def test_bad_options_are_one_line_and_exit_2(
    tmp_path: Path, tiny: Path, extra: list[str], message: str
) -> None:
    db = tmp_path / "meal.db"
    code, output = run_session(db, tiny, "", *extra)
    assert code == 2 and message in output
    assert not db.exists()


def test_an_existing_db_needs_resume_and_resume_needs_a_db(tmp_path: Path, tiny: Path) -> None:
    db = tmp_path / "meal.db"
    db.write_bytes(b"")
    code, output = run_session(db, tiny, "")
    assert code == 2 and "pass --resume" in output
    code, output = run_session(tmp_path / "none.db", tiny, "", "--resume")
    assert code == 2 and "no session" in output


def test_a_missing_image_and_a_non_image_file_are_named(tmp_path: Path) -> None:
    with pytest.raises(BiteaskInputError, match="no image file"):
        check_image(tmp_path / "plate.png", "--images")
    (tmp_path / "plate.png").write_text("not a picture", encoding="utf-8")
    with pytest.raises(BiteaskInputError, match=r"plate\.png is not an image"):
        folder_bites(tmp_path)
    (tmp_path / "plate.png").write_bytes(b"\x89PNG\r\n\x1a\n" + bytes(16))
    (bite,) = folder_bites(tmp_path)
    assert bite.image.image_id == "plate" and not bite.truth_known


# ------------------------------------------- things that go away mid-meal ---


class ScriptedFront:
    """A front end that answers from a list (it speaks the real FrontEnd protocol)."""

    def __init__(self, replies: list[str]) -> None:
        self.replies: Iterator[str] = iter(replies)
        self.asked: list[Question] = []
        self.told: list[str] = []

    async def ask(self, question: Question) -> Reply:
        self.asked.append(question)
        return Reply(next(self.replies, "stop"), 0.0, "script")

    async def tell(self, message: str) -> None:
        self.told.append(message)


class FlakyBackend:
    """The session's backend, with a model server that is away for its first ``down`` calls."""

    def __init__(self, inner: Backend, down: int) -> None:
        self.inner, self.down = inner, down
        self.name, self.model, self.simulated = inner.name, inner.model, inner.simulated

    def ask(self, query: Query) -> list[Answer]:
        if self.down > 0:
            self.down -= 1
            raise ConnectionError("the model server went away")
        return self.inner.ask(query)


def _session(tmp_path: Path, tiny: Path, front: ScriptedFront) -> Session:
    settings = SessionSettings(rule_m1="always", rule_m2="always", outcome="person")
    return open_session(tmp_path / "meal.db", front, SessionSources(dishes=str(tiny)), settings)


def test_a_model_server_that_goes_away_is_told_and_nothing_is_lost(
    tmp_path: Path, tiny: Path
) -> None:
    # The server is away for two calls: two "try again?" questions come first.
    front = ScriptedFront(["retry", "retry", "banana", "scoop", "yes", "stop"])
    session = _session(tmp_path, tiny, front)
    session.backend = FlakyBackend(session.backend, down=2)
    assert asyncio.run(session.run()) == "stop"
    assert [q.kind.value for q in front.asked[:3]] == ["retry", "retry", "label"]
    assert "I cannot reach the model." in front.asked[0].text
    with SessionLog.open(tmp_path / "meal.db") as log:
        errors = log.events("error")
        assert [e.key for e in errors] == [
            "bite-1/t-1/m1/model/error-1",
            "bite-1/t-1/m1/model/error-2",
        ]
        assert "ConnectionError: the model server went away" in errors[0].data["error"]
        assert log.find("bite-1/t-1/m1/model") is not None


def test_a_robot_that_disconnects_is_told_and_the_person_can_stop(
    tmp_path: Path, tiny: Path
) -> None:
    front = ScriptedFront(["banana", "scoop", "retry", "stop"])
    session = _session(tmp_path, tiny, front)
    session.robot = SimulatedRobot(disconnect_after=0)
    assert asyncio.run(session.run()) == "stop"
    assert [q.kind.value for q in front.asked] == ["label", "action", "retry", "retry"]
    assert "The robot is not connected." in front.asked[2].text
    with SessionLog.open(tmp_path / "meal.db") as log:
        assert log.find("bite-1/t-1/robot") is not None  # the command is kept
        assert log.events("robot_outcome") == []
        assert len(log.events("error")) == 2


def test_the_workload_follows_this_persons_questions(tmp_path: Path, tiny: Path) -> None:
    # DecayingWorkload for mobility_limited: w0 = 0.20, Δ_label 0.15, Δ_action 0.10,
    # Δ_confirm 0.05, λ = 0.5; w = w0 + Δ(now) + Σ Δ(past)·e^(−λ·(clock − clock_past)).
    # "always" asks both modules, and the person says "Did I get it?" (confirm).
    #   bite 1, clock 0: m1 0.20 + 0.15 = 0.35; then label@0
    #                    m2 0.20 + 0.10 + 0.15 = 0.45; then action@0, confirm@0
    #   bite 2, clock 1: m1 0.35 + (0.15 + 0.10 + 0.05)·e^−0.5 = 0.35 + 0.181959 = 0.531959
    #                    m2 0.30 + 0.181959 + 0.15 (label@1) = 0.631959
    db = tmp_path / "meal.db"
    code, output = run_session(db, tiny, "1\n" * 6)
    assert code == 0, output
    with SessionLog.open(db) as log:
        decisions = [
            (e.data["module"], e.data["clock"], e.data["workload"]) for e in log.events("decision")
        ]
    assert [(m, c) for m, c, _ in decisions] == [("m1", 0), ("m2", 0), ("m1", 1), ("m2", 1)]
    assert [round(w, 6) for _, _, w in decisions] == [0.35, 0.45, 0.531959, 0.631959]
