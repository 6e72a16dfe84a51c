"""``biteask session`` SIGKILLed at the question after the robot refused a goal (issue 24).

The robot is the loopback rosbridge server speaking ada_feeding, its watchdog
not OK: the AcquireFood goal goes out and is rejected ("Action goal was
rejected"), so the session logs ``robot_refused`` and asks "The robot
refused: … Try again?". The process is killed there; the resumed one (the
watchdog OK again) asks that same question, never "Did I get it?" (the dish
"tiny", rules "always", the outcome the robot's: a meal resumed right shows
no outcome question at all).
"""

from __future__ import annotations

import os
import queue
import signal
import subprocess
import sys
from collections.abc import Iterator
from pathlib import Path

import pytest

pytest.importorskip("roslibpy")
pytest.importorskip("websockets")

from biteask.live.log import SessionLog
from live_testkit import TINY, question_ids
from rosbridge_server import REJECTED, RosbridgeLoopback

pytestmark = pytest.mark.slow  # the slow tier: pytest -m 'not slow' leaves it out

TIMEOUT_S = 60.0
RETRY = "bite-1/t-1/robot/refused-1/retry"


@pytest.fixture
def robot() -> Iterator[RosbridgeLoopback]:
    with RosbridgeLoopback() as loopback:
        loopback.speak_ada_feeding()
        yield loopback


def _start(db: Path, port: int, resume: bool) -> subprocess.Popen[str]:
    dishes = db.parent / "tiny.toml"
    dishes.write_text(TINY, encoding="utf-8")
    args = [sys.executable, "-m", "biteask.cli", "session", "--db", str(db)]
    args += ["--dishes", str(dishes), "--robot", f"rosbridge:127.0.0.1:{port}"]
    args += ["--rule-m1", "always", "--rule-m2", "always"]
    args += ["--resume"] if resume else []
    return subprocess.Popen(
        args,
        stdin=subprocess.PIPE,
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        text=True,
        env={**os.environ, "PYTHONUNBUFFERED": "1"},
    )


def _answer(
    proc: subprocess.Popen[str], shown: queue.Queue[str | None], until: str | None
) -> list[str]:
    """Answer "1" to each question ``proc`` shows, up to ``until`` (unanswered); the ids shown."""
    assert proc.stdin is not None
    ids: list[str] = []
    while (qid := shown.get(timeout=TIMEOUT_S)) is not None:
        ids.append(qid)
        if qid == until:
            break
        proc.stdin.write("1\n")
        proc.stdin.flush()
    return ids


@pytest.mark.skipif(sys.platform == "win32", reason="SIGKILL")
def test_a_meal_killed_at_the_refusals_question_resumes_at_it(
    tmp_path: Path, robot: RosbridgeLoopback
) -> None:
    robot.watchdog_ok = False  # ada_watchdog: the e-stop or F/T sensor is not OK
    db = tmp_path / "meal.db"
    proc = _start(db, robot.port, resume=False)
    try:
        shown = _answer(proc, question_ids(proc), RETRY)
    finally:
        proc.send_signal(signal.SIGKILL)
        proc.wait(timeout=TIMEOUT_S)
    assert shown == ["bite-1/t-1/m1", "bite-1/t-1/m2", RETRY]
    assert robot.refusals == [("AcquireFood", REJECTED)]
    with SessionLog.open(db) as log:
        assert log.find("bite-1/t-1/robot/sent") is not None  # out, then rejected
        assert log.find("bite-1/t-1/robot/refused-1") is not None
        assert log.find("bite-1/t-1/robot/robot") is None  # no report: the kill came first
    robot.watchdog_ok = True
    again = _start(db, robot.port, resume=True)
    resumed = _answer(again, question_ids(again), None)
    assert again.wait(timeout=TIMEOUT_S) == 0
    # The refusal's question again, not "Did I get it?" (bite-1/t-1/outcome): no attempt was made.
    assert resumed == [RETRY, "bite-2/t-1/m1", "bite-2/t-1/m2"]
    with SessionLog.open(db) as log:
        outcome = log.find("bite-1/t-1/robot/outcome")
        assert outcome is not None and outcome.data["source"] == "robot"
        assert [e.data["status"] for e in log.events("robot_outcome")] == ["SUCCESS", "SUCCESS"]
        assert log.find("bite-1/t-2/m1") is None  # the refusal used no timestep
    assert robot.refusals == [("AcquireFood", REJECTED)]  # the goal sent again was taken
