"""The item's history a rule sees: how many attempts, what failed, who asked, what repeats.

:class:`ItemHistory` is one instance's (what :meth:`~biteask.rules.Rule.decide`
takes), :class:`HistoryArrays` many instances' (what the engine fills). The
truth is never in it: only what the robot tried, and what it and the person
reported. :class:`~biteask.rules.TimestepFeatures` documents each field.
"""

from __future__ import annotations

from dataclasses import dataclass, fields
from typing import Any

import numpy as np

from biteask.outputs import BoolArray, FloatArray, IntArray


@dataclass(frozen=True)
class HistoryArrays:
    """The item's history of many instances (see :class:`TimestepFeatures`)."""

    attempt: IntArray
    failures: IntArray
    asked: BoolArray
    upstream_asked: BoolArray
    meal: IntArray | None = None
    #: The decision's seeded draw (see :class:`TimestepFeatures`), when given with the history.
    draw: FloatArray | None = None
    food_failures: IntArray | None = None
    food_asked: BoolArray | None = None
    repeats_failure: BoolArray | None = None
    fork_report: FloatArray | None = None

    def part(self, lo: int, hi: int) -> HistoryArrays:
        """Instances ``lo`` … ``hi − 1`` (views)."""
        parts: dict[str, Any] = {}
        for f in fields(self):
            value = getattr(self, f.name)
            parts[f.name] = None if value is None else value[lo:hi]
        return HistoryArrays(**parts)


@dataclass(frozen=True)
class ItemHistory:
    """The item's history of one instance, for :meth:`Rule.decide`.

    >>> ItemHistory(attempt=2, failures=1).arrays().attempt.tolist()
    [2]
    """

    attempt: int = 1
    failures: int = 0
    asked: bool = False
    upstream_asked: bool = False
    #: The decision's seeded draw in [0, 1), for a rule that asks at random (None: none).
    draw: float | None = None
    food_failures: int = 0
    food_asked: bool = False
    #: This module's answer now is one the robot acted on at a failed attempt of this
    #: item; None where the answers tried are not known (a rule then takes every
    #: retry to repeat one).
    repeats_failure: bool | None = None
    #: The robot's food-on-fork report after this item's last failed attempt: NaN at a
    #: first attempt (no failure yet); None where the robot reports nothing.
    fork_report: float | None = None

    def __post_init__(self) -> None:
        if self.attempt < 1 or not 0 <= self.failures < self.attempt:
            raise ValueError(
                f"an item's history needs attempt >= 1 and 0 <= failures < attempt, got "
                f"attempt {self.attempt}, failures {self.failures}"
            )
        if self.food_failures < 0:
            raise ValueError(f"food_failures must be >= 0, got {self.food_failures}")
        if self.repeats_failure and not self.failures:
            raise ValueError("repeats_failure needs an earlier failed attempt (failures >= 1)")
        if self.fork_report is not None and not (
            np.isnan(self.fork_report) or 0.0 <= self.fork_report <= 1.0
        ):
            raise ValueError(f"fork_report must be NaN or in [0, 1], got {self.fork_report}")
        if self.draw is not None and not 0.0 <= self.draw < 1.0:
            raise ValueError(f"a decision's draw must lie in [0, 1), got {self.draw}")

    def arrays(self) -> HistoryArrays:
        """This history as arrays of one instance."""
        return HistoryArrays(
            np.array([self.attempt], dtype=np.int64),
            np.array([self.failures], dtype=np.int64),
            np.array([self.asked]),
            np.array([self.upstream_asked]),
            None,
            None if self.draw is None else np.array([self.draw], dtype=np.float64),
            np.array([self.food_failures], dtype=np.int64),
            np.array([self.food_asked]),
            None if self.repeats_failure is None else np.array([self.repeats_failure]),
            None if self.fork_report is None else np.array([self.fork_report], dtype=np.float64),
        )
