"""How often the robot executes a right bite: the ``[execution]`` table of a simulator profile.

One source for both simulators. The offline engine
(:mod:`biteask.protocol.slips`) lets a bite where every module was right (or
asked) slip with probability ``1 − success(action, food)``; the live
:class:`~biteask.robot.simulated.SimulatedRobot` draws a bite with the food's
own action against the same number. ``foods[food]`` (a food's own rate, with
its own action) wins over ``actions[action]``; an action the table does not
list always succeeds (1.0), as every bite did before the table existed.
``report`` (optional) is the noise of the robot's food-on-fork report after a
bite (:class:`~biteask.robot.fork_report.ForkReportModel`; None: the robot
reports nothing).

>>> table = ExecutionTable({"skewer": 0.71}, {"banana": 0.5})
>>> table.success("skewer", "strawberry"), table.success("skewer", "banana")
(0.71, 0.5)
>>> table.success("scoop", "oatmeal")
1.0
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import TYPE_CHECKING

from biteask.robot.fork_report import ForkReportModel

if TYPE_CHECKING:
    from biteask.backends.base import Backend

__all__ = ["ExecutionTable", "execution_of", "success_probability"]


@dataclass(frozen=True)
class ExecutionTable:
    """Success probability of a bite with the right action: per action, per food overriding."""

    actions: Mapping[str, float] = field(default_factory=dict)
    foods: Mapping[str, float] = field(default_factory=dict)
    #: The food-on-fork report's noise (``[execution.report]``), or None: no report.
    report: ForkReportModel | None = None

    def __post_init__(self) -> None:
        for where, table in (("actions", self.actions), ("foods", self.foods)):
            for key, p in table.items():
                if not 0.0 <= p <= 1.0:
                    raise ValueError(f"execution.{where}.{key}: must be in [0, 1], got {p}")

    def success(self, action: str, food: str | None = None) -> float:
        """P(the bite of ``food`` with its own ``action`` is acquired)."""
        if food is not None and food in self.foods:
            return float(self.foods[food])
        return float(self.actions.get(action, 1.0))


def success_probability(
    table: ExecutionTable | None, action: str, food: str | None, default: float
) -> float:
    """``table``'s success of (``action``, ``food``), or ``default`` without a table.

    The one function both simulators call: the offline engine with default
    1.0 (a right bite always lands, as before), the live robot with its own
    default (0.9, see :class:`~biteask.robot.simulated.SuccessModel`).
    """
    return default if table is None else table.success(action, food)


def execution_of(backend: Backend) -> ExecutionTable | None:
    """The execution table of ``backend``'s simulator profile (through wrappers), or None."""
    from biteask.backends.simulated.backend import SimulatedBackend

    inner: object = backend
    while not isinstance(inner, SimulatedBackend) and hasattr(inner, "inner"):
        inner = inner.inner
    return inner.profile.execution if isinstance(inner, SimulatedBackend) else None
