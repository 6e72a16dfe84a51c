"""The live session is one class per job: its robot steps are an object, not a half of it.

``RobotSteps`` once was a mixin of ``Session`` whose ``_ask``, ``_ask_food``
and ``_tell`` only raised ``NotImplementedError`` until ``Session`` overrode
them. Now the session hands the steps what they need; no class in
``biteask.live`` keeps such a stub, and the steps run with no session at all.
"""

from __future__ import annotations

import ast
import asyncio
from collections.abc import Sequence
from pathlib import Path

import pytest

from biteask.foods import default_catalog
from biteask.live.log import SessionLog
from biteask.live.questions import BACK, Question, QuestionKind, Reply
from biteask.live.robot_steps import RobotSteps
from biteask.live.session import Session
from biteask.live.session_data import SessionSettings
from biteask.robot.base import AcquisitionOutcome, AcquisitionStatus, Attempt, RobotStatus
from biteask.spec import QueryType

LIVE = Path(__file__).parents[1] / "src" / "biteask" / "live"
LIVE_MODULES = sorted(LIVE.rglob("*.py"))


def _is_abstract(method: ast.FunctionDef | ast.AsyncFunctionDef) -> bool:
    """Whether ``method`` is marked ``@abstractmethod`` (or ``@abc.abstractmethod``)."""
    names = {
        d.attr if isinstance(d, ast.Attribute) else getattr(d, "id", "")
        for d in method.decorator_list
    }
    return "abstractmethod" in names


def _only_raises_not_implemented(method: ast.FunctionDef | ast.AsyncFunctionDef) -> bool:
    body = method.body
    if body and isinstance(body[0], ast.Expr) and isinstance(body[0].value, ast.Constant):
        body = body[1:]  # the docstring
    if len(body) != 1 or not isinstance(body[0], ast.Raise) or body[0].exc is None:
        return False
    raised = body[0].exc
    if isinstance(raised, ast.Call):
        raised = raised.func
    return isinstance(raised, ast.Name) and raised.id == "NotImplementedError"


def stub_methods(source: str) -> list[str]:
    """``Class.method`` for each method of ``source`` whose body only raises NotImplementedError.

    A method marked ``abstractmethod`` is a genuine abstract base's, not a stub.
    """
    found = []
    for node in ast.walk(ast.parse(source)):
        if not isinstance(node, ast.ClassDef):
            continue
        for item in node.body:
            if (
                isinstance(item, ast.FunctionDef | ast.AsyncFunctionDef)
                and _only_raises_not_implemented(item)
                and not _is_abstract(item)
            ):
                found.append(f"{node.name}.{item.name}")
    return found


def test_the_stub_check_finds_a_stub_and_spares_an_abstract_method() -> None:
    source = '''
import abc
class Half:
    async def _ask(self, question):
        """Asked by the other half."""
        raise NotImplementedError
    def _tell(self, words):
        raise NotImplementedError("the session tells")
    def real(self):
        return 1
class Base(abc.ABC):
    @abc.abstractmethod
    def must(self):
        raise NotImplementedError
'''
    assert stub_methods(source) == ["Half._ask", "Half._tell"]


def test_the_live_package_is_found() -> None:
    assert LIVE / "session.py" in LIVE_MODULES and LIVE / "robot_steps.py" in LIVE_MODULES


@pytest.mark.parametrize("path", LIVE_MODULES, ids=lambda p: p.name)
def test_no_live_class_has_a_stub_method(path: Path) -> None:
    assert stub_methods(path.read_text(encoding="utf-8")) == [], path.name


def test_the_session_does_not_inherit_its_robot_steps() -> None:
    mixed_in = [c.__name__ for c in Session.__mro__ if c.__module__ == RobotSteps.__module__]
    assert mixed_in == []
    assert not issubclass(Session, RobotSteps)


class _StoppedOnce:
    """A robot whose first attempt is stopped (CANCELED) and whose next one gets the bite."""

    name = "stopped-once"

    def __init__(self) -> None:
        self.commands: list[tuple[str, str]] = []

    async def acquire(
        self, food: str, action: str, item_id: str | None = None, *, attempt: Attempt | None = None
    ) -> AcquisitionOutcome:
        self.commands.append((food, action))
        if attempt is not None:
            attempt.sent()
        first = len(self.commands) == 1
        status = AcquisitionStatus.CANCELED if first else AcquisitionStatus.SUCCESS
        return AcquisitionOutcome(status, "scripted")

    async def cancel(self) -> None:
        pass

    async def status(self) -> RobotStatus:
        return RobotStatus(connected=True, busy=False)


def test_the_robot_steps_run_a_stopped_attempt_with_no_session(tmp_path: Path) -> None:
    asked: list[Question] = []
    told: list[str] = []
    noted: list[QueryType] = []
    food_asks: list[tuple[str, str, list[str]]] = []

    async def ask(question: Question) -> Reply:
        asked.append(question)
        value = BACK if question.kind is QuestionKind.STOPPED else "skewer"
        return Reply(value, 0.0, "script")

    async def ask_food(qid: str, guess: str, plate: Sequence[str]) -> str:
        food_asks.append((qid, guess, list(plate)))
        return "strawberry"

    async def tell(words: str) -> None:
        told.append(words)

    robot = _StoppedOnce()
    with SessionLog.create(tmp_path / "meal.db", {}) as log:
        steps = RobotSteps(
            log=log,
            robot=robot,
            catalog=default_catalog(),
            settings=SessionSettings(),
            ask=ask,
            ask_food=ask_food,
            tell=tell,
            note=noted.append,
        )
        got = asyncio.run(steps.attempt(1, 1, "banana", "scoop"))
        outcome = log.find("bite-1/t-1/robot-2/outcome")
        assert outcome is not None and outcome.data["source"] == "robot"
    # Stopped, then Back: the person chose the food and the action, and the robot got it.
    assert got is True
    assert robot.commands == [("banana", "scoop"), ("strawberry", "skewer")]
    assert [q.id for q in asked] == ["bite-1/t-1/robot/stopped", "bite-1/t-1/robot/back/m2"]
    assert food_asks == [("bite-1/t-1/robot/back/m1", "banana", [])]
    assert noted == [QueryType.LABEL, QueryType.ACTION]
    assert told == ["I got the strawberry."]


def test_no_class_of_the_live_session_is_built_of_another_s_halves() -> None:
    # ModuleDecisions was a mixin of Session that read Session's fields; now it is an
    # object the session holds. No class in biteask.live subclasses another of biteask.live.
    trees = {path: ast.parse(path.read_text(encoding="utf-8")) for path in LIVE_MODULES}
    ours = {
        node.name
        for tree in trees.values()
        for node in ast.walk(tree)
        if isinstance(node, ast.ClassDef)
    }
    inherited = sorted(
        (path.name, node.name, base.id)
        for path, tree in trees.items()
        for node in ast.walk(tree)
        if isinstance(node, ast.ClassDef)
        for base in node.bases
        if isinstance(base, ast.Name) and base.id in ours
    )
    assert inherited == [], inherited
    assert Session.__bases__ == (object,)
