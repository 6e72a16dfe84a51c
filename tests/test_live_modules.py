"""A live meal of a ``--modules`` pipeline: m3 (the bite size) asked after m2, on stdin and in
the log, its rows exported, and the pipelines a live meal cannot run refused."""

from __future__ import annotations

import asyncio
import json
import os
import subprocess
import sys
from collections.abc import Iterator
from pathlib import Path

import pytest
from typer.testing import CliRunner

from biteask.cli import app
from biteask.formats.modules import load_modules
from biteask.live.export import export_sessions
from biteask.live.history import MealStep, food_answer
from biteask.live.log import SessionLog
from biteask.live.questions import Question, Reply
from biteask.live.session_data import SessionSettings
from biteask.live.session_setup import SessionSources, open_session
from biteask.spec import M2
from live_testkit import ALWAYS, question_ids
from openai_testkit import make_png, stub
from web_server import free_port

pytestmark = pytest.mark.slow  # the slow tier: pytest -m 'not slow' leaves it out

ROOT = Path(__file__).resolve().parents[1]
THREE = ROOT / "examples" / "three_modules.toml"


class ScriptedFront:
    """A front end that answers from a list (it speaks the real FrontEnd protocol)."""

    def __init__(self, replies: list[str]) -> None:
        self.replies: Iterator[str] = iter(replies)
        self.asked: list[Question] = []

    async def ask(self, question: Question) -> Reply:
        self.asked.append(question)
        return Reply(next(self.replies, "stop"), 0.0, "script")

    async def tell(self, message: str) -> None:
        pass


def _scripted_meal(tmp_path: Path, tiny: Path, replies: list[str]) -> ScriptedFront:
    front = ScriptedFront(replies)
    settings = SessionSettings(rule_m1="always", rule_m2="always", outcome="person")
    sources = SessionSources(dishes=str(tiny), modules=str(THREE))
    session = open_session(tmp_path / "meal.db", front, sources, settings)
    assert asyncio.run(session.run()) == "finished"
    return front


# -------------------------------------------------------- a whole meal ---


def test_a_three_module_meal_asks_m3_after_m2_and_the_command_carries_its_answer(
    tmp_path: Path, tiny: Path
) -> None:
    # "always" asks every module; the person names the food, the action, the bite size,
    # then says the bite was got: 4 questions a bite.
    replies = ["banana", "scoop", "small", "yes", "strawberry", "skewer", "large", "yes"]
    front = _scripted_meal(tmp_path, tiny, replies)
    assert [q.id for q in front.asked] == [
        f"bite-{b}/t-1/{about}" for b in (1, 2) for about in ("m1", "m2", "m3", "outcome")
    ]
    m3 = front.asked[2]
    # examples/three_modules.toml: question = "Action: {upstream}\nHow large a bite?".
    assert (m3.kind.value, m3.text) == ("action", "The banana: how large a bite?")
    assert sorted(c.value for c in m3.choices) == ["large", "medium", "small"]
    assert m3.choices[0].text.endswith("(my choice)")
    with SessionLog.open(tmp_path / "meal.db") as log:
        start = log.find("start")
        assert start is not None and start.data["modules"] == ["m1", "m2", "m3"]
        decisions = [(e.data["bite"], e.data["module"]) for e in log.events("decision")]
        assert decisions == [(1, "m1"), (1, "m2"), (1, "m3"), (2, "m1"), (2, "m2"), (2, "m3")]
        # m3 is told m2's answer: the person's action, not the model's.
        told = log.find("bite-1/t-1/m3/model")
        assert told is not None and told.data["upstream"] == "scoop"
        command = log.find("bite-1/t-1/robot")
        assert command is not None
        assert command.data == {
            "robot": "simulated",
            "food": "banana",
            "action": "scoop",
            "bite": 1,
            "extras": {"m3": "small"},
        }
        second = log.find("bite-2/t-1/robot")
        assert second is not None and second.data["extras"] == {"m3": "large"}
        # Neither banana nor strawberry is in m3's by_food table: default "medium".
        image = log.find("bite-1/image")
        assert image is not None and image.data["truths"] == {"m3": "medium"}
        # The meal's memory reads m3's answer from the command, never m2's action.
        assert food_answer(log, 2, load_modules(THREE)[2], "banana") == "small"
        assert food_answer(log, 2, M2, "banana") == "scoop"


def test_the_export_writes_an_m3_row_per_timestep(tmp_path: Path, tiny: Path) -> None:
    replies = ["banana", "scoop", "small", "yes", "strawberry", "skewer", "large", "yes"]
    _scripted_meal(tmp_path, tiny, replies)
    counts = export_sessions([tmp_path / "meal.db"], tmp_path / "out")
    assert (counts.decisions, counts.labels) == (6, 8)
    lines = (tmp_path / "out" / "decisions.jsonl").read_text(encoding="utf-8").splitlines()
    rows = [json.loads(line) for line in lines]
    assert [(r["item"], r["module"]) for r in rows] == [
        (1, "m1"),
        (1, "m2"),
        (1, "m3"),
        (2, "m1"),
        (2, "m2"),
        (2, "m3"),
    ]
    # Asked, the truth is the person's answer.
    assert [r["target"] for r in rows if r["module"] == "m3"] == ["small", "large"]
    assert all(r["queried"] for r in rows)
    labels = (tmp_path / "out" / "labels.jsonl").read_text(encoding="utf-8").splitlines()
    m3 = [json.loads(line) for line in labels if '"bite-1/t-1/m3"' in line]
    assert [(x["module"], x["upstream"], x["answer"]) for x in m3] == [("m3", "scoop", "small")]


def test_a_three_module_meal_on_stdin(tmp_path: Path, tiny: Path) -> None:
    db = tmp_path / "meal.db"
    args = ["session", "--db", str(db), "--dishes", str(tiny), *ALWAYS, "--modules", str(THREE)]
    # Answer 1 (the robot's guess, its choice, "yes") to all: 2 bites x 4 questions.
    result = CliRunner().invoke(app, args, input="1\n" * 8)
    assert result.exit_code == 0, result.output
    assert result.output.count("how large a bite?") == 2
    assert "The banana: how large a bite?" in result.output
    with SessionLog.open(db) as log:
        assert len(log.events("answer")) == 8
        for bite in (1, 2):
            m3 = log.find(f"bite-{bite}/t-1/m3/decision")
            command = log.find(f"bite-{bite}/t-1/robot")
            assert m3 is not None and command is not None
            # The person took the robot's choice: the command carries m3's own answer.
            assert command.data["extras"] == {"m3": m3.data["answer"]}


def test_the_paper_pipeline_keeps_its_log_as_before(tmp_path: Path, tiny: Path) -> None:
    # Without --modules no event names modules or extras (the log is the one it always was).
    db = tmp_path / "meal.db"
    args = ["session", "--db", str(db), "--dishes", str(tiny), *ALWAYS]
    assert CliRunner().invoke(app, args, input="1\n" * 6).exit_code == 0
    with SessionLog.open(db) as log:
        assert "modules" not in log.meta["sources"]
        start, command = log.find("start"), log.find("bite-1/t-1/robot")
        image = log.find("bite-1/image")
        assert start is not None and "modules" not in start.data
        assert command is not None and "extras" not in command.data
        assert image is not None and "truths" not in image.data


def test_a_module_the_command_does_not_name_is_an_error_not_m2s_answer() -> None:
    step = MealStep(1, 1, "banana", "scoop", False, {"m3": "small"})
    m3 = load_modules(THREE)[2]
    assert (step.answer_of(M2), step.answer_of(m3)) == ("scoop", "small")
    with pytest.raises(ValueError, match="unknown module 'm3'"):
        MealStep(1, 1, "banana", "scoop", False).answer_of(m3)


# ------------------------------------------------------------- resume ---


def test_killed_at_m3_the_session_resumes_at_m3(tmp_path: Path, tiny: Path) -> None:
    db = tmp_path / "meal.db"

    def start(resume: bool) -> subprocess.Popen[str]:
        args = [sys.executable, "-m", "biteask.cli", "session", "--db", str(db)]
        args += ["--dishes", str(tiny), *ALWAYS, "--modules", str(THREE)]
        return subprocess.Popen(
            [*args, *(["--resume"] if resume else [])],
            stdin=subprocess.PIPE,
            stdout=subprocess.PIPE,
            stderr=subprocess.STDOUT,
            text=True,
            env={**os.environ, "PYTHONUNBUFFERED": "1"},
        )

    def answer(proc: subprocess.Popen[str]) -> None:
        assert proc.stdin is not None
        proc.stdin.write("1\n")
        proc.stdin.flush()

    proc = start(False)
    shown = question_ids(proc)
    assert shown.get(timeout=60) == "bite-1/t-1/m1"
    answer(proc)
    assert shown.get(timeout=60) == "bite-1/t-1/m2"
    answer(proc)
    assert shown.get(timeout=60) == "bite-1/t-1/m3"
    proc.kill()
    proc.wait(timeout=60)
    proc = start(True)
    shown = question_ids(proc)
    # The same question again: m1's and m2's answers are kept, not asked again.
    assert shown.get(timeout=60) == "bite-1/t-1/m3"
    seen = ["bite-1/t-1/m3"]
    while True:
        answer(proc)
        qid = shown.get(timeout=60)
        if qid is None:
            break
        seen.append(qid)
    assert proc.wait(timeout=60) == 0
    assert seen == [
        "bite-1/t-1/m3",
        "bite-1/t-1/outcome",
        "bite-2/t-1/m1",
        "bite-2/t-1/m2",
        "bite-2/t-1/m3",
        "bite-2/t-1/outcome",
    ]
    with SessionLog.open(db) as log:
        answered = [e.data["question"] for e in log.events("answer")]
        assert len(answered) == len(set(answered)) == 8
        command = log.find("bite-1/t-1/robot")
        assert command is not None and set(command.data["extras"]) == {"m3"}


# ---------------------------------------------------------- bad input ---

ONE = 'schema = "biteask.modules/1"\n[[modules]]\nbuiltin = "m1"\n'
NO_M2 = """schema = "biteask.modules/1"
[[modules]]
builtin = "m1"
[[modules]]
name = "m9"
title = "ripeness m9"
query_type = "label"
upstream = "m1"
answers = ["ripe", "unripe"]
question = "Food: {upstream}\\nIs it ripe?"
truth = {default = "ripe"}
"""
STOP_ANSWER = THREE.read_text(encoding="utf-8").replace('"large"', '"stop"')


@pytest.mark.parametrize(
    ("text", "message"),
    [
        (ONE, "field `modules`: a live meal needs m2 (the action the robot takes) second"),
        (NO_M2, "this file has m9"),
        (STOP_ANSWER, "field `modules.2.answers`: 'stop' is a word the person says"),
        (None, "--modules: "),
    ],
)
def test_a_pipeline_a_live_meal_cannot_run_is_refused(
    tmp_path: Path, tiny: Path, text: str | None, message: str
) -> None:
    modules = tmp_path / "modules.toml"
    if text is not None:
        modules.write_text(text, encoding="utf-8")
    db = tmp_path / "meal.db"
    args = ["session", "--db", str(db), "--dishes", str(tiny), *ALWAYS, "--modules", str(modules)]
    result = CliRunner().invoke(app, args, input="")
    assert result.exit_code == 2, result.output
    assert message in result.output and "modules.toml" in result.output
    assert "Traceback" not in result.output
    assert not db.exists()


def test_serve_refuses_such_a_pipeline_before_it_listens(tmp_path: Path) -> None:
    modules = tmp_path / "modules.toml"
    modules.write_text(ONE, encoding="utf-8")
    args = [sys.executable, "-m", "biteask.cli", "serve", "--dir", str(tmp_path / "s")]
    args += ["--port", str(free_port()), "--modules", str(modules)]
    done = subprocess.run(args, capture_output=True, text=True, timeout=120, check=False)
    assert done.returncode == 2, done.stdout + done.stderr
    assert "a live meal needs m2" in done.stdout + done.stderr
    assert not (tmp_path / "s").exists()


def test_the_openai_backend_refuses_m3_at_the_start(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    images = tmp_path / "plates"
    make_png(images / "a.png", color=(200, 80, 40))
    db = tmp_path / "meal.db"
    with stub() as server:
        monkeypatch.setenv("OPENAI_BASE_URL", server.base_url)
        monkeypatch.delenv("OPENAI_API_KEY", raising=False)
        args = ["session", "--backend", "openai:test-model", "--images", str(images)]
        args += ["--db", str(db), *ALWAYS, "--modules", str(THREE)]
        result = CliRunner().invoke(app, args, input="1\n")
        requests = len(server.state.requests)
    assert result.exit_code == 2, result.output
    assert "--modules: the openai backend answers m1 and m2 only, not m3" in result.output
    assert requests == 0 and not db.exists()


def test_a_rule_that_plans_a_bite_of_m1_and_m2_is_refused_with_more_modules(
    tmp_path: Path, tiny: Path
) -> None:
    db = tmp_path / "meal.db"
    args = ["session", "--db", str(db), "--dishes", str(tiny), "--modules", str(THREE)]
    args += ["--rule-m2", "which_module", "--epsilon-m2", "none"]
    result = CliRunner().invoke(app, args, input="")
    assert result.exit_code == 2, result.output
    assert "--rule-m2: which_module plans a bite of m1 and m2 only" in result.output
    assert not db.exists()


def test_a_second_meal_with_the_memory_file_recalls_m3s_answers(tmp_path: Path, tiny: Path) -> None:
    settings = SessionSettings(
        rule_m1="always", rule_m2="always", outcome="person", memory_file=str(tmp_path / "m.db")
    )
    sources = SessionSources(dishes=str(tiny), modules=str(THREE))
    first = ScriptedFront(
        ["banana", "scoop", "small", "yes", "strawberry", "skewer", "large", "yes"]
    )
    meal = open_session(tmp_path / "one.db", first, sources, settings)
    assert asyncio.run(meal.run()) == "finished"
    again = ScriptedFront(["yes", "yes"])
    meal = open_session(tmp_path / "two.db", again, sources, settings)
    assert asyncio.run(meal.run()) == "finished"
    # Same plates, same questions: only "Did I get it?" is asked again.
    assert [q.id for q in again.asked] == ["bite-1/t-1/outcome", "bite-2/t-1/outcome"]
    with SessionLog.open(tmp_path / "two.db") as log:
        commands = [(e.data["action"], e.data["extras"]) for e in log.events("robot_command")]
        m3 = log.find("bite-1/t-1/m3/decision")
        assert m3 is not None and m3.data["remembered"] and not m3.data["queried"]
    assert commands == [("scoop", {"m3": "small"}), ("skewer", {"m3": "large"})]


def _queried_by_module(db: Path) -> dict[str, list[bool]]:
    with SessionLog.open(db) as log:
        asked: dict[str, list[bool]] = {}
        for event in log.events("decision"):
            asked.setdefault(str(event.data["module"]), []).append(bool(event.data["queried"]))
    return asked


@pytest.mark.parametrize("own", [True, False])
def test_m3_with_its_own_rule_decides_apart_from_m2(tmp_path: Path, tiny: Path, own: bool) -> None:
    # m2 never asks (baseline); with --rule m3=always m3 asks at every decision, without it m3
    # takes m2's rule and never asks.
    db = tmp_path / "meal.db"
    args = ["session", "--db", str(db), "--dishes", str(tiny), "--modules", str(THREE)]
    args += ["--rule-m1", "always", "--rule-m2", "baseline", "--outcome", "person"]
    args += ["--rule", "m3=always"] if own else []
    result = CliRunner().invoke(app, args, input="1\n" * 40)
    assert result.exit_code == 0, result.output
    asked = _queried_by_module(db)
    assert asked["m1"] and all(asked["m1"])
    assert len(asked["m3"]) == len(asked["m2"]) == len(asked["m1"])
    assert not any(asked["m2"])
    assert asked["m3"] == [own] * len(asked["m3"])
    with SessionLog.open(db) as log:
        assert log.meta["settings"].get("rules") == ([["m3", "always"]] if own else None)


def test_rule_m2_given_as_rule_m2_equals_is_the_same_meal(tmp_path: Path, tiny: Path) -> None:
    runs = {}
    for name, option in (("alias", ["--rule", "m2=baseline"]), ("old", ["--rule-m2", "baseline"])):
        db = tmp_path / f"{name}.db"
        args = ["session", "--db", str(db), "--dishes", str(tiny), "--modules", str(THREE)]
        args += ["--rule-m1", "always", "--outcome", "person", *option]
        assert CliRunner().invoke(app, args, input="1\n" * 40).exit_code == 0
        runs[name] = _queried_by_module(db)
    assert runs["alias"] == runs["old"]
    assert not any(runs["alias"]["m2"])


@pytest.mark.parametrize(
    ("rule", "message"),
    [
        ("m4=always", "--rule: 'm4' is not a module of the pipeline; expected one of m1, m2, m3"),
        ("m3=nope", "--rule m3: unknown rule 'nope'; expected some of baseline, always"),
        ("m3", "--rule: expected MODULE=NAME (e.g. m3=always), got 'm3'"),
    ],
)
def test_a_bad_rule_option_exits_2_on_one_line(
    tmp_path: Path, tiny: Path, rule: str, message: str
) -> None:
    db = tmp_path / "meal.db"
    args = ["session", "--db", str(db), "--dishes", str(tiny), "--modules", str(THREE)]
    result = CliRunner().invoke(app, [*args, *ALWAYS, "--rule", rule], input="")
    assert result.exit_code == 2, result.output
    assert message in " ".join(result.output.split())
    assert "Traceback" not in result.output
    assert not db.exists()


def test_serve_refuses_a_rule_for_a_module_not_in_the_pipeline_before_it_listens(
    tmp_path: Path,
) -> None:
    args = [sys.executable, "-m", "biteask.cli", "serve", "--dir", str(tmp_path / "s")]
    args += ["--port", str(free_port()), "--modules", str(THREE), "--rule", "m4=always"]
    done = subprocess.run(args, capture_output=True, text=True, timeout=120, check=False)
    assert done.returncode == 2, done.stdout + done.stderr
    assert "--rule: 'm4' is not a module of the pipeline" in done.stdout + done.stderr
    assert not (tmp_path / "s").exists()
