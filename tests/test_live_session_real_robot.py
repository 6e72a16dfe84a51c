"""Whole sessions against the loopback robot answering as the real stack does (ada_feeding
ros2-devel behind rosbridge_suite; see tests/rosbridge_server.py): STOP is a stopped motion
although the result says 99, a rejected goal is said plainly and is no attempt, and a robot
that stays out of reach is said so within a bounded time and lets the person end the meal.

Each test failed on the code before (a miss and a timestep used, a hang, a settle for ever).
"""

from __future__ import annotations

import asyncio
import threading
from pathlib import Path

import pytest

pytest.importorskip("roslibpy")
pytest.importorskip("websockets")

from biteask.live.log import SessionLog
from biteask.live.questions import Question, QuestionKind, Reply
from biteask.live.session import Session
from biteask.live.session_data import SessionSettings
from biteask.live.session_setup import SessionSources, open_session
from biteask.robot import safety
from biteask.robot.rosbridge import RosbridgeRobot
from live_testkit import TINY
from rosbridge_server import REJECTED, RosbridgeLoopback
from test_live_session_stop import ScriptedFront

TIMEOUT_S = 25.0


def _session(tmp_path: Path, port: int, front: ScriptedFront) -> Session:
    dishes = tmp_path / "tiny.toml"
    dishes.write_text(TINY, encoding="utf-8")
    sources = SessionSources(dishes=str(dishes), robot=f"rosbridge:127.0.0.1:{port}")
    settings = SessionSettings(rule_m1="always", rule_m2="always")
    session = open_session(tmp_path / "meal.db", front, sources, settings)
    assert isinstance(session.robot, RosbridgeRobot)
    session.robot.connect_timeout = 1.0
    return session


def _run(session: Session, when_moving: object = None) -> str:
    """Run the meal; ``when_moving(loop)`` is called on a thread once a goal is held."""

    async def go() -> str:
        loop = asyncio.get_running_loop()
        if callable(when_moving):
            threading.Thread(target=when_moving, args=(loop,), daemon=True).start()
        return await asyncio.wait_for(session.run(), TIMEOUT_S)

    try:
        return asyncio.run(go())
    finally:
        session.log.close()


class LetGoFront(ScriptedFront):
    """Answers from a list; at the first question of ``kind``, calls ``then`` (the robot heals)."""

    def __init__(self, replies: list[str], kind: QuestionKind, then: object) -> None:
        super().__init__(replies)
        self.kind, self.then = kind, then

    async def ask(self, question: Question) -> Reply:
        if question.kind is self.kind and callable(self.then):
            self.then()
            self.then = None
        return await super().ask(question)


def test_stop_on_the_real_arm_is_stopped_with_back_first_and_uses_no_timestep(
    tmp_path: Path,
) -> None:
    with RosbridgeLoopback() as server:
        server.speak_ada_feeding(hold=True)

        def let_go() -> None:
            server.actions["AcquireFood"].hold = False

        front = LetGoFront(
            ["banana", "scoop", "resume", "strawberry", "skewer"], QuestionKind.STOPPED, let_go
        )
        session = _session(tmp_path, server.port, front)

        def stop_when_moving(loop: asyncio.AbstractEventLoop) -> None:
            if server.goal_arrived.wait(TIMEOUT_S):
                asyncio.run_coroutine_threadsafe(session.robot.cancel(), loop)

        assert _run(session, stop_when_moving) == "finished"
    stopped = front.asked[2]
    assert stopped.kind is QuestionKind.STOPPED, [q.id for q in front.asked]
    assert stopped.choices[0].value == "back"
    with SessionLog.open(tmp_path / "meal.db") as log:
        assert log.find("bite-1/t-1/robot/robot").data["status"] == "CANCELED"  # type: ignore[union-attr]
        assert log.find("bite-1/t-1/robot/outcome") is None  # a stop is not a miss
        assert log.find("bite-1/t-2/m1") is None  # and used no timestep
    # ada_feeding's selector is told of no stopped attempt.
    assert len([c for c in server.ops("call_service") if "action_report" in c["service"]]) == 2


def test_a_goal_the_robot_rejects_is_said_plainly_and_is_no_attempt(tmp_path: Path) -> None:
    with RosbridgeLoopback() as server:
        server.speak_ada_feeding()
        server.watchdog_ok = False  # ada_watchdog: the e-stop or F/T sensor is not OK

        def watchdog_ok() -> None:
            server.watchdog_ok = True

        front = LetGoFront(
            ["banana", "scoop", "retry", "strawberry", "skewer"], QuestionKind.RETRY, watchdog_ok
        )
        session = _session(tmp_path, server.port, front)
        assert _run(session) == "finished"
    refused = front.asked[2]
    assert refused.id == "bite-1/t-1/robot/refused-1/retry"
    assert refused.text.startswith(f"The robot refused: AcquireFood: {REJECTED}.")
    with SessionLog.open(tmp_path / "meal.db") as log:
        assert len(log.events("robot_refused")) == 1
        outcomes = [e.data["status"] for e in log.events("robot_outcome")]
        assert outcomes == ["SUCCESS", "SUCCESS"]  # the refusal counted as nothing
        assert log.find("bite-1/t-2/m1") is None
    assert server.refusals == [("AcquireFood", REJECTED)]


def test_a_robot_that_stays_away_is_said_so_in_bounded_time_and_the_meal_can_end(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.setattr(safety, "SETTLE_GIVE_UP_S", 2.0, raising=False)
    with RosbridgeLoopback() as server:
        server.speak_ada_feeding(hold=True)
        front = ScriptedFront(["banana", "scoop", "stop"])
        session = _session(tmp_path, server.port, front)

        def go_away(_: asyncio.AbstractEventLoop) -> None:
            if server.goal_arrived.wait(TIMEOUT_S):
                server.refusing = True  # every reconnect is refused from now on
                server.drop()

        assert _run(session, go_away) == "stop"
    away = front.asked[2]
    assert away.kind is QuestionKind.UNREACHABLE and away.controls == ("q",)
    assert "emergency stop" in away.text
    with SessionLog.open(tmp_path / "meal.db") as log:
        (gone,) = log.events("robot_unreachable")
        assert "2 s" in gone.data["error"]
        assert log.find("end").data["reason"] == "stop"  # type: ignore[union-attr]
