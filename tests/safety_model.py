"""The parts of the safety state machine (``test_safety_state_machine.py``): a virtual clock, an
arm that speaks the Robot protocol, and one server life (engine, page, guarded robot).

**The clock.** :class:`VirtualLoop` is an asyncio loop whose time moves only when nothing is
ready to run: a sleep of 10 s (the page's watchdog, the guard window, the settle loop's pause)
takes no real time, so a sequence of steps is cheap and timing-free. Model calls run inline
(:class:`InlineExecutor`), not in a thread, and so do the log's commits (``inline=True``), so
nothing happens behind the loop's back.

**The arm.** :class:`Arm` holds the goals. They outlive a dropped link and a killed server, as
a real arm's do: only the arm finishing, or a cancel that reaches it, ends one. It answers as
ada_feeding does, seen through RosbridgeRobot: a goal is refused while another is active or the
watchdog fails, and a cancelled goal ends CANCELED (the 99 of a stopped tree, read as a stop).
"""

from __future__ import annotations

import asyncio
import concurrent.futures
import dataclasses
import functools
import selectors
import tempfile
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from biteask.live.log import SessionLog
from biteask.live.session import Session
from biteask.live.session_data import SessionSettings
from biteask.live.session_setup import SessionSources, open_session
from biteask.robot.base import (
    AcquisitionOutcome,
    AcquisitionStatus,
    Attempt,
    RobotDisconnected,
    RobotRefused,
    RobotStatus,
)
from biteask.web.front import WebFrontEnd
from biteask.web.motion import PageGuardedRobot
from live_testkit import TINY

HEARTBEAT_TIMEOUT_S = 4.0
#: Killed lives, unfinished: a SIGKILLed process runs no ``finally``, so its coroutines must
#: not be closed (which would run theirs) while the run goes on.
GRAVEYARD: list[asyncio.Task[str]] = []


class _VirtualSelector(selectors.DefaultSelector):
    """A selector that never waits: asked to sleep, it moves the clock on instead."""

    def __init__(self, now: float) -> None:
        super().__init__()
        self.now = now

    def select(self, timeout: float | None = None) -> list[tuple[selectors.SelectorKey, int]]:
        events = super().select(0)
        if not events and timeout is not None and timeout > 0:
            self.now += timeout
        return events


@functools.cache
def _template() -> Session:
    """A session of the meal, made once: reading the catalogs and fitting costs 0.3 s a time."""
    folder = Path(tempfile.mkdtemp(prefix="biteask-safety-"))
    dishes = folder / "tiny.toml"
    dishes.write_text(TINY, encoding="utf-8")
    sources = SessionSources(dishes=str(dishes))
    settings = SessionSettings(rule_m1="always", rule_m2="always", confirm_next=True)
    session = open_session(folder / "template.db", WebFrontEnd(), sources, settings)
    session.log.close()
    return session


class VirtualLoop(asyncio.SelectorEventLoop):
    """An asyncio loop on virtual time (starting at ``now``)."""

    def __init__(self, now: float) -> None:
        self._virtual = _VirtualSelector(now)
        super().__init__(self._virtual)
        self.set_default_executor(InlineExecutor())
        # A killed server's tasks are dropped unfinished: that is the point, not an error.
        self.set_exception_handler(lambda loop, context: None)

    def time(self) -> float:
        """The virtual time, seconds."""
        return self._virtual.now


class InlineExecutor(concurrent.futures.ThreadPoolExecutor):
    """Runs each call at once, in the caller's thread (asyncio.to_thread without a thread)."""

    def submit(self, fn: Callable[..., Any], /, *args: Any, **kwargs: Any) -> Any:
        future: concurrent.futures.Future[Any] = concurrent.futures.Future()
        try:
            future.set_result(fn(*args, **kwargs))
        except BaseException as exc:  # handed to the awaiting coroutine, as a thread would
            future.set_exception(exc)
        return future


@dataclass
class Goal:
    """One goal on the arm: the attempt it is for, when it started, who waits for its result."""

    key: str
    started: float
    waiter: asyncio.Future[AcquisitionOutcome]


def _tell(goal: Goal, result: AcquisitionOutcome | BaseException) -> None:
    """Hand ``result`` to the goal's waiter, if that server is still alive to hear it."""
    waiter = goal.waiter
    if waiter.get_loop().is_closed() or waiter.done():
        return
    if isinstance(result, BaseException):
        waiter.set_exception(result)
    else:
        waiter.set_result(result)


@dataclass
class Arm:
    """A robot arm behind the Robot protocol; its goals survive links and servers."""

    name: str = "arm"
    link_up: bool = True
    goals: list[Goal] = field(default_factory=list)
    #: (time, key) of every goal started, and the most goals ever active at once.
    started: list[tuple[float, str]] = field(default_factory=list)
    most_active: int = 0
    #: ada_feeding's watchdog (ada_watchdog_listener.ok()); goals refused, by key.
    watchdog_ok: bool = True
    refused: list[str] = field(default_factory=list)

    async def acquire(
        self,
        food: str,
        action: str,
        item_id: str | None = None,
        *,
        attempt: Attempt | None = None,
    ) -> AcquisitionOutcome:
        """Start a goal and wait for its end (the test's robot events end it)."""
        if not self.link_up:
            raise RobotDisconnected("the arm's link is down")
        loop = asyncio.get_running_loop()
        key = attempt.key if attempt is not None else "?"
        if self.goals or not self.watchdog_ok:
            # create_action_servers.py get_goal_callback: REJECT unless the watchdog is OK and
            # no goal is active; rosbridge then answers "Action goal was rejected".
            self.refused.append(key)
            raise RobotRefused("AcquireFood: Action goal was rejected")
        goal = Goal(key, loop.time(), loop.create_future())
        self.goals.append(goal)
        self.started.append((goal.started, key))
        self.most_active = max(self.most_active, len(self.goals))
        if attempt is not None:
            attempt.sent()
        return await goal.waiter

    def end(self, status: AcquisitionStatus) -> None:
        """The arm finishes its oldest goal with ``status`` (heard only over a live link)."""
        if self.goals:
            goal = self.goals.pop(0)
            if self.link_up:
                _tell(goal, AcquisitionOutcome(status, "arm"))

    def drop_link(self) -> None:
        """The link goes: every waiter hears RobotDisconnected, every goal goes on."""
        self.link_up = False
        for goal in self.goals:
            _tell(goal, RobotDisconnected("the arm's link dropped"))

    async def cancel(self) -> None:
        """Cancel every goal, if the link is up."""
        if not self.link_up:
            raise RobotDisconnected("the arm's link is down")
        goals, self.goals = self.goals, []
        for goal in goals:
            # create_action_servers.py execute_callback: preempt_goal, goal_handle.canceled(),
            # result 99 (MoveToTree.get_result of the stopped tree): RosbridgeRobot says CANCELED.
            _tell(goal, AcquisitionOutcome(AcquisitionStatus.CANCELED, "AcquireFood: status = 99"))

    async def status(self) -> RobotStatus:
        """Connected if the link is up; busy while a goal is active."""
        return RobotStatus(self.link_up, self.link_up and bool(self.goals))


@dataclass
class ServerLife:
    """One life of the server: its loop, the engine on the log, the page's front and robot."""

    loop: VirtualLoop
    engine: Session
    front: WebFrontEnd
    robot: PageGuardedRobot
    task: asyncio.Task[str]

    @classmethod
    def start(cls, db: Path, arm: Arm, now: float, guard_s: float) -> ServerLife:
        """Open (or resume) the meal in ``db`` on a new loop at virtual time ``now``."""
        loop = VirtualLoop(now)
        front = WebFrontEnd()
        resume = db.exists()
        template = _template()
        # Commits inline: on virtual time a commit thread would finish behind the clock's back.
        log = (
            SessionLog.open(db, inline=True)
            if resume
            else SessionLog.create(db, template.log.meta, inline=True)
        )
        # The template's parts (backend, rules, bites) hold no state of a meal: shared.
        engine = dataclasses.replace(template, log=log, front=front, history=[], clock=0)
        robot = PageGuardedRobot(
            arm, front, engine.log, HEARTBEAT_TIMEOUT_S, loop.time, lambda: guard_s, resumed=resume
        )
        engine.robot = robot
        task = loop.create_task(engine.run())
        return cls(loop, engine, front, robot, task)

    def run(self, seconds: float, press: Callable[[], object] | None = None) -> object:
        """``press`` (inside the loop), then ``seconds`` of virtual time; what ``press`` gave."""

        async def step() -> object:
            given = press() if press is not None else None
            await asyncio.sleep(seconds)
            return given

        return self.loop.run_until_complete(step())

    def dispose(self) -> None:
        """A test is done with this life: dropped as :meth:`kill` drops it (no process dies)."""
        self.kill()

    def kill(self) -> None:
        """SIGKILL: nothing of this life runs again; its log connection goes with it."""
        GRAVEYARD.append(self.task)
        self.engine.log.close()
        self.loop.close()
