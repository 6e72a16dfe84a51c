"""A session killed at a question (SIGKILL) resumes there: no answer lost or duplicated."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import threading
from collections import Counter
from pathlib import Path

import pytest

from biteask.live.log import SessionLog
from live_testkit import question_ids

pytestmark = pytest.mark.slow  # the slow tier: pytest -m 'not slow' leaves it out

FOUR = """schema = "biteask.dishes/1"

[[dishes]]
name = "four"
split = "test"
description = "Four items."
items = ["banana", "strawberry", "broccoli", "chicken"]
"""
#: 4 bites x (food, action, "Did I get it?") with every answer 1.
QUESTIONS = 12
TIMEOUT = 60.0


def _start(db: Path, dishes: Path, resume: bool) -> subprocess.Popen[str]:
    args = [sys.executable, "-m", "biteask.cli", "session", "--db", str(db)]
    args += ["--dishes", str(dishes), "--rule-m1", "always", "--rule-m2", "always"]
    args += ["--outcome", "person", *(["--resume"] if resume else [])]
    env = {**os.environ, "PYTHONUNBUFFERED": "1"}
    return subprocess.Popen(
        args,
        stdin=subprocess.PIPE,
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        text=True,
        env=env,
    )


@pytest.mark.skipif(sys.platform == "win32", reason="SIGKILL")
def test_killed_at_every_question_the_session_resumes_there(tmp_path: Path) -> None:
    dishes = tmp_path / "four.toml"
    dishes.write_text(FOUR, encoding="utf-8")
    db = tmp_path / "meal.db"
    kills, killed_at, resumed_at = 0, [], []
    resume = False
    while True:
        proc = _start(db, dishes, resume)
        shown = question_ids(proc)
        first = shown.get(timeout=TIMEOUT)
        if first is None:  # the meal has ended
            assert proc.wait(timeout=TIMEOUT) == 0
            break
        if resume:
            resumed_at.append(first)
        # Answer the question on screen, then kill the process at the next one.
        assert proc.stdin is not None
        proc.stdin.write("1\n")
        proc.stdin.flush()
        following = shown.get(timeout=TIMEOUT)
        if following is None:
            assert proc.wait(timeout=TIMEOUT) == 0
            break
        proc.send_signal(signal.SIGKILL)
        proc.wait(timeout=TIMEOUT)
        killed_at.append(following)
        kills += 1
        resume = True
    # Killed at questions 2..12 (the last answer ends the meal, nothing to kill at).
    assert kills == QUESTIONS - 1
    assert resumed_at == killed_at
    with SessionLog.open(db) as log:
        answers = log.events("answer")
        questions = log.events("question")
        end = log.find("end")
    assert end is not None and end.data["reason"] == "finished"
    keys = Counter(a.key for a in answers)
    assert len(answers) == QUESTIONS and max(keys.values()) == 1
    # A question shown again after a kill is logged once (its key is its id).
    assert len(questions) == QUESTIONS
    assert [a.data["question"] for a in answers] == [q.key for q in questions]


def _snapshot(db: Path) -> dict[str, dict[str, object]]:
    """The answers on disk now, by key."""
    with SessionLog.open(db) as log:
        return {str(a.key): a.data for a in log.events("answer")}


@pytest.mark.skipif(sys.platform == "win32", reason="SIGKILL")
def test_twenty_kills_at_any_moment_lose_no_answer_and_double_none(tmp_path: Path) -> None:
    # A kill lands anywhere: while a question waits, just after an answer is
    # typed (before or after it is logged), during the robot's attempt or
    # while the next model call is logged. Seeded, so a failure reproduces.
    import random

    rng = random.Random(20)
    dishes = tmp_path / "four.toml"
    dishes.write_text(FOUR, encoding="utf-8")
    db = tmp_path / "meal.db"
    seen: dict[str, dict[str, object]] = {}
    kills, resume = 0, False
    while True:
        proc = _start(db, dishes, resume)
        shown = question_ids(proc)
        # Mostly no answer before the kill, so that 20 kills fit in one meal of 12 questions.
        answers_before_kill = rng.choice((0, 0, 1)) if kills < 20 else QUESTIONS
        ended = False
        for _ in range(answers_before_kill + 1):
            question = shown.get(timeout=TIMEOUT)
            if question is None:
                ended = True
                break
            if _ == answers_before_kill:
                break  # kill while this question waits, or just after the last answer
            assert proc.stdin is not None
            proc.stdin.write("1\n")
            proc.stdin.flush()
        if ended:
            assert proc.wait(timeout=TIMEOUT) == 0
            break
        threading.Event().wait(rng.uniform(0.0, 0.05))
        proc.send_signal(signal.SIGKILL)
        proc.wait(timeout=TIMEOUT)
        kills += 1
        resume = True
        now = _snapshot(db)
        # Nothing once on disk is lost or changed by a later kill.
        assert all(now.get(key) == data for key, data in seen.items())
        seen = now
    assert kills == 20
    with SessionLog.open(db) as log:
        answers = log.events("answer")
        end = log.find("end")
    assert end is not None and end.data["reason"] == "finished"
    keys = Counter(a.key for a in answers)
    assert len(answers) == QUESTIONS and max(keys.values()) == 1
    assert all(_snapshot(db).get(key) == data for key, data in seen.items())


@pytest.mark.skipif(sys.platform == "win32", reason="flock")
def test_a_second_session_on_the_same_log_is_refused(tmp_path: Path) -> None:
    from typer.testing import CliRunner

    from biteask.cli import app

    dishes = tmp_path / "four.toml"
    dishes.write_text(FOUR, encoding="utf-8")
    db = tmp_path / "meal.db"
    proc = _start(db, dishes, resume=False)
    try:
        assert question_ids(proc).get(timeout=TIMEOUT) is not None  # it waits at a question
        args = ["session", "--db", str(db), "--dishes", str(dishes), "--resume"]
        result = CliRunner().invoke(app, args, input="1\n")
        assert result.exit_code == 2, result.output
        assert f"another `biteask session` (pid {proc.pid}) is writing this session log" in (
            " ".join(result.output.split())
        )
    finally:
        proc.kill()
        proc.wait(timeout=TIMEOUT)
    # Once the first is gone, the log resumes.
    with SessionLog.open(db) as log:
        assert log.events("question")
