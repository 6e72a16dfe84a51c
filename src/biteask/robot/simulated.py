"""The simulated robot: a seeded success model per food and action, so a meal runs with no arm.

Whether an attempt gets the bite is one draw against the success probability
of (food, action): ``right`` when the action is the one the food catalog names
for that food, ``wrong`` otherwise, unless ``overrides`` gives that pair its
own probability. A session names each attempt (its key, ``bite-1/t-2/robot``),
and the draw of that attempt comes from a generator keyed by the meal's seed
and that key alone (:func:`attempt_draw`): a meal killed and resumed any number
of times draws the same number for the same attempt as the meal never killed.
A call without an attempt (a script, a doctest) draws from the robot's own
sequential generator instead: same seed, same sequence of calls, same outcomes.

With a report model (the profile's ``[execution.report]``, on the model's
``execution`` table) each attempt also reports a food-on-fork probability,
drawn from the attempt's own key ``KEY/fork`` (:func:`fork_report_of`): food
is on the fork exactly when the attempt got the bite (this robot acquires
nothing it was not sent for, so a miss leaves the fork empty).
"""

from __future__ import annotations

import asyncio
import contextlib
import hashlib
from collections.abc import Mapping
from dataclasses import dataclass, field

import numpy as np

from biteask.errors import BiteaskInputError
from biteask.foods import FoodCatalog, default_catalog
from biteask.robot.base import (
    AcquisitionOutcome,
    AcquisitionStatus,
    Attempt,
    RobotDisconnected,
    RobotStatus,
)
from biteask.robot.execution import ExecutionTable, success_probability


def attempt_draw(seed: int, key: str) -> float:
    """The uniform draw in [0, 1) of the attempt ``key`` of the meal seeded ``seed``.

    The key is hashed with SHA-256 (stable across processes, unlike ``hash``)
    into the entropy of a :class:`numpy.random.SeedSequence` with the seed, so
    each (seed, attempt) pair has its own stream, independent of every other.

    >>> attempt_draw(0, "bite-1/t-1/robot") == attempt_draw(0, "bite-1/t-1/robot")
    True
    >>> attempt_draw(0, "bite-1/t-1/robot") != attempt_draw(0, "bite-1/t-1/robot-2")
    True
    """
    digest = hashlib.sha256(key.encode("utf-8")).digest()
    words = [int.from_bytes(digest[i : i + 4], "big") for i in range(0, 16, 4)]
    sequence = np.random.SeedSequence([seed, *words])
    return float(np.random.default_rng(sequence).random())


@dataclass(frozen=True)
class SuccessModel:
    """The probability that one attempt acquires the bite, per food and action.

    A food's own action (``catalog.action_of(food)``) succeeds with the
    ``execution`` table's probability of (action, food), the very number the
    offline engine slips against (:func:`biteask.robot.execution.success_probability`,
    one source for both simulators); without a table, with ``right``, by
    default **0.9** (the robot fumbles one right bite in ten). ``wrong``
    (default 0.1) applies to every other action and to a food the catalog
    does not know; ``overrides[(food, action)]`` replaces either. The
    defaults say a robot with the right action usually gets the bite and
    with a wrong one rarely does (skewering soup is not a plan).

    >>> model = SuccessModel()
    >>> model.probability("strawberry", "skewer"), model.probability("strawberry", "twirl")
    (0.9, 0.1)
    >>> SuccessModel(execution=ExecutionTable({"skewer": 0.71})).probability("banana", "skewer")
    0.71
    """

    right: float = 0.9
    wrong: float = 0.1
    overrides: Mapping[tuple[str, str], float] = field(default_factory=dict)
    catalog: FoodCatalog = field(default_factory=default_catalog)
    #: A simulator profile's ``[execution]`` table (None: ``right`` for every right bite).
    execution: ExecutionTable | None = None

    def __post_init__(self) -> None:
        named = {"right": self.right, "wrong": self.wrong}
        for (food, action), p in self.overrides.items():
            named[f"overrides[{food!r}, {action!r}]"] = p
        for where, p in named.items():
            if not 0.0 <= p <= 1.0:
                raise BiteaskInputError(where, f"a probability must be in [0, 1], got {p}")

    def probability(self, food: str, action: str) -> float:
        """The success probability of acquiring ``food`` with ``action``."""
        if action not in self.catalog.actions:
            known = ", ".join(self.catalog.actions)
            raise BiteaskInputError("action", f"unknown action {action!r}; expected one of {known}")
        if (food, action) in self.overrides:
            return self.overrides[(food, action)]
        known_food = food in self.catalog.food_actions
        if known_food and self.catalog.action_of(food) == action:
            return success_probability(self.execution, action, food, self.right)
        return self.wrong


def fork_report_of(
    execution: ExecutionTable | None, seed: int, key: str, on_fork: bool
) -> float | None:
    """The attempt ``key``'s food-on-fork report (None without a report model).

    Drawn by the report model's inverse CDF from the attempt's own uniform
    ``attempt_draw(seed, key + "/fork")``: the same attempt always reports the
    same number, in a resumed session too.

    >>> from biteask.robot.fork_report import ForkReportModel
    >>> table = ExecutionTable(report=ForkReportModel())
    >>> fork_report_of(table, 0, "bite-1/t-1/robot", True) == fork_report_of(
    ...     table, 0, "bite-1/t-1/robot", True
    ... )
    True
    >>> fork_report_of(None, 0, "bite-1/t-1/robot", True) is None
    True
    """
    if execution is None or execution.report is None:
        return None
    return execution.report.report(on_fork, attempt_draw(seed, key + "/fork"))


class SimulatedRobot:
    """A :class:`~biteask.robot.base.Robot` that draws each outcome from a :class:`SuccessModel`.

    ``latency`` seconds pass in each attempt (0 by default: tests and
    benchmarks do not wait); ``cancel()`` ends every attempt in flight with
    CANCELED. A miss is reported as ``failure_status`` (MOTION_FAILED by
    default: the motion did not bring the bite). ``disconnect_after=n`` makes
    attempt ``n + 1`` and everything after it raise
    :class:`~biteask.robot.base.RobotDisconnected`, the way a robot that goes
    away mid-meal does, so the session's handling of it can be tried.

    >>> import asyncio
    >>> robot = SimulatedRobot(seed=0)
    >>> asyncio.run(robot.acquire("strawberry", "skewer")).status.name
    'SUCCESS'
    """

    name = "simulated"

    def __init__(
        self,
        *,
        seed: int = 0,
        rng: np.random.Generator | None = None,
        model: SuccessModel | None = None,
        latency: float = 0.0,
        failure_status: AcquisitionStatus = AcquisitionStatus.MOTION_FAILED,
        disconnect_after: int | None = None,
    ) -> None:
        if latency < 0:
            raise BiteaskInputError("latency", f"must be at least 0 seconds, got {latency}")
        self.model = model or SuccessModel()
        self.latency = latency
        self.failure_status = failure_status
        self.disconnect_after = disconnect_after
        self.attempts = 0
        self.seed = seed
        self._rng = rng if rng is not None else np.random.default_rng(seed)
        self._in_flight: set[asyncio.Event] = set()

    async def acquire(
        self,
        food: str,
        action: str,
        item_id: str | None = None,
        *,
        attempt: Attempt | None = None,
    ) -> AcquisitionOutcome:
        """Attempt ``food`` with ``action``; ``item_id`` is only echoed in the detail."""
        if self.disconnect_after is not None and self.attempts >= self.disconnect_after:
            raise RobotDisconnected(f"simulated robot disconnected after {self.attempts} attempts")
        p = self.model.probability(food, action)
        self.attempts += 1
        draw = self._rng.random() if attempt is None else attempt_draw(self.seed, attempt.key)
        hit = bool(draw < p)
        if attempt is not None:
            attempt.sent()
        cancelled = asyncio.Event()
        self._in_flight.add(cancelled)
        try:
            if self.latency > 0:
                with contextlib.suppress(TimeoutError):
                    await asyncio.wait_for(cancelled.wait(), self.latency)
        finally:
            self._in_flight.discard(cancelled)
        what = f"{action} {food}" + (f" (item {item_id})" if item_id else "")
        if cancelled.is_set():
            return AcquisitionOutcome(AcquisitionStatus.CANCELED, f"{what}: cancelled")
        report = self._report(attempt, hit)
        if hit:
            detail = f"{what}: acquired (p={p:g})"
            return AcquisitionOutcome(AcquisitionStatus.SUCCESS, detail, report)
        return AcquisitionOutcome(self.failure_status, f"{what}: missed (p={p:g})", report)

    def _report(self, attempt: Attempt | None, hit: bool) -> float | None:
        """The attempt's food-on-fork report: keyed by the attempt, else the robot's sequence."""
        execution = self.model.execution
        if execution is None or execution.report is None:
            return None
        if attempt is None:  # no key: the robot's own sequence, as its outcome's draw
            return execution.report.report(hit, float(self._rng.random()))
        return fork_report_of(execution, self.seed, attempt.key, hit)

    def recall(self, food: str, action: str, key: str) -> AcquisitionOutcome | None:
        """How the attempt ``key`` ended, for a session resumed after its report was lost.

        The simulated arm finishes every motion it is sent, and its draw is the
        attempt's own (:func:`attempt_draw`), so it can say: a killed meal then
        goes on as the unkilled one. A real arm cannot (the person is asked).
        """
        p = self.model.probability(food, action)
        hit = attempt_draw(self.seed, key) < p
        status = AcquisitionStatus.SUCCESS if hit else self.failure_status
        detail = f"{action} {food}: recalled after a restart (p={p:g})"
        return AcquisitionOutcome(
            status, detail, fork_report_of(self.model.execution, self.seed, key, hit)
        )

    async def cancel(self) -> None:
        """STOP: every attempt in flight returns CANCELED."""
        for event in self._in_flight:
            event.set()

    async def status(self) -> RobotStatus:
        """Connected unless past ``disconnect_after``; busy while an attempt is in flight."""
        if self.disconnect_after is not None and self.attempts >= self.disconnect_after:
            return RobotStatus(connected=False, busy=False, detail="simulated: disconnected")
        return RobotStatus(connected=True, busy=bool(self._in_flight), detail="simulated")
