"""The food-on-fork report live: the simulated robot draws it by the attempt's key, the session
logs it with the robot's outcome, and rules read it back from the log (a resumed session too)."""

from __future__ import annotations

import asyncio
import math
from pathlib import Path

import pytest
from scipy import stats

from biteask.live.history import fork_report, item_history
from biteask.live.log import SessionLog
from biteask.live.questions import Question, Reply
from biteask.live.session_data import SessionSettings
from biteask.live.session_setup import SessionSources, open_session
from biteask.robot.base import AcquisitionOutcome, AcquisitionStatus, Attempt
from biteask.robot.execution import ExecutionTable
from biteask.robot.fork_report import ForkReportModel
from biteask.robot.simulated import SimulatedRobot, SuccessModel, attempt_draw, fork_report_of
from biteask.spec import M1, M2

#: a = 0.75, κ = 4: Beta(3, 1) with food on the fork (report u^(1/3)), Beta(1, 3) without
#: (report 1 − (1 − u)^(1/3)).
TABLE = ExecutionTable({}, {}, ForkReportModel(accuracy=0.75, concentration=4.0))
KEY = "bite-1/t-1/robot"


def robot(right: float, seed: int = 4) -> SimulatedRobot:
    """A robot whose every bite lands with probability ``right`` (its table's report model)."""
    rates = {action: right for action in ("skewer", "scoop", "twirl")}
    table = ExecutionTable(rates, {}, TABLE.report)
    return SimulatedRobot(seed=seed, model=SuccessModel(wrong=right, execution=table))


def test_the_simulated_robots_report_is_keyed_by_the_attempt() -> None:
    u = attempt_draw(4, KEY + "/fork")
    for right, on_fork in ((1.0, True), (0.0, False)):
        got = asyncio.run(robot(right).acquire("banana", "skewer", attempt=Attempt(KEY)))
        assert got.succeeded is on_fork
        expected = u ** (1 / 3) if on_fork else 1 - (1 - u) ** (1 / 3)
        assert got.food_on_fork == pytest.approx(expected)
        assert got.food_on_fork == pytest.approx(
            stats.beta.ppf(u, *((3, 1) if on_fork else (1, 3)))
        )
        # Again, from another robot of the same seed, and as recalled after a restart.
        again = asyncio.run(robot(right).acquire("banana", "skewer", attempt=Attempt(KEY)))
        assert again.food_on_fork == got.food_on_fork
        recalled = robot(right).recall("banana", "skewer", KEY)
        assert recalled is not None and recalled.food_on_fork == got.food_on_fork
    other = asyncio.run(robot(1.0).acquire("banana", "skewer", attempt=Attempt(KEY + "-2")))
    assert other.food_on_fork != got.food_on_fork
    assert fork_report_of(TABLE, 4, KEY, True) == pytest.approx(u ** (1 / 3))


def test_without_a_report_model_the_robot_reports_nothing() -> None:
    plain = SimulatedRobot(seed=4, model=SuccessModel(execution=ExecutionTable({"skewer": 0.5})))
    assert asyncio.run(plain.acquire("banana", "skewer", attempt=Attempt(KEY))).food_on_fork is None
    assert asyncio.run(SimulatedRobot(seed=4).acquire("banana", "skewer")).food_on_fork is None
    assert AcquisitionOutcome(AcquisitionStatus.SUCCESS).food_on_fork is None
    # Without a key the robot's own sequence: the same seed, the same reports.
    first = [asyncio.run(robot(0.0).acquire("banana", "skewer")).food_on_fork for _ in range(1)]
    assert first == [asyncio.run(robot(0.0).acquire("banana", "skewer")).food_on_fork]
    assert first[0] is not None and 0.0 <= first[0] <= 1.0


class Front:
    """Answers every question with its first choice; a stop once the meal has gone far enough."""

    def __init__(self) -> None:
        self.asked: list[Question] = []

    async def ask(self, question: Question) -> Reply:
        self.asked.append(question)
        choice = question.choices[0].value if question.choices else "stop"
        return Reply(choice if len(self.asked) < 40 else "stop", 0.0, "script")

    async def tell(self, message: str) -> None:
        return None


def test_a_meal_logs_each_report_and_rules_read_the_last_failed_one(
    tmp_path: Path, tiny: Path
) -> None:
    db = tmp_path / "meal.db"
    settings = SessionSettings(rule_m1="baseline", rule_m2="baseline", outcome="robot")
    session = open_session(db, Front(), SessionSources(dishes=str(tiny)), settings)
    session.robot = robot(0.0)  # every attempt misses: each bite fails T times
    asyncio.run(session.run())
    with SessionLog.open(db) as log:  # a resumed session reads this very log
        outcomes = log.events("robot_outcome")
        assert outcomes, "the robot was sent no command"
        for event in outcomes:
            assert event.key is not None
            key = event.key.removesuffix("/robot")
            u = attempt_draw(4, key + "/fork")
            # Every attempt missed: an empty fork, Beta(1, 3).
            assert event.data["food_on_fork"] == pytest.approx(1 - (1 - u) ** (1 / 3))
        first = log.find("bite-1/t-1/robot/robot")
        second = log.find("bite-1/t-2/robot/robot")
        assert first is not None and second is not None
        for module in (M1, M2):
            assert math.isnan(item_history(log, 1, 1, module).fork_report)  # type: ignore[arg-type]
            assert item_history(log, 1, 2, module).fork_report == first.data["food_on_fork"]
            assert item_history(log, 1, 3, module).fork_report == second.data["food_on_fork"]
        assert math.isnan(fork_report(log, 2, 1))  # type: ignore[arg-type]


def test_a_log_without_reports_gives_none(tmp_path: Path) -> None:
    with SessionLog.create(tmp_path / "meal.db", {"kind": "test"}) as log:
        log.append(
            "robot_command",
            {"robot": "sim", "food": "banana", "action": "skewer", "bite": 1},
            key=KEY,
        )
        data = {"status": "MOTION_FAILED", "code": 2, "detail": "", "succeeded": False}
        log.append("robot_outcome", data, key=f"{KEY}/robot")
        log.append(
            "outcome",
            {"bite": 1, "timestep": 1, "succeeded": False, "source": "robot"},
            key=f"{KEY}/outcome",
        )
        assert fork_report(log, 1, 2) is None
        assert item_history(log, 1, 2, M1).fork_report is None
