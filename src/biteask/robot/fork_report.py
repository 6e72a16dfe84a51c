"""The robot's own report after a bite: how likely the fork holds food.

The real feeding stack (ada_feeding) publishes, after an acquisition, a
food-on-fork probability (``ada_feeding_msgs/msg/FoodOnForkDetection``; its
web app reads it with thresholds 0.25 and 0.75). :class:`ForkReportModel`
is the noise model both simulators draw that report from (the offline engine,
:mod:`biteask.protocol.fork_reports`; the live
:class:`~biteask.robot.simulated.SimulatedRobot`), and rules may read it as a
likelihood (:meth:`ForkReportModel.density`).

What is on the fork. After a successful bite the fork holds food. After a
FAILED bite it holds food only if the first module's label was wrong: the
robot acquired the item that label names, not the one wanted — with
probability ``wrong_item_on_fork``. A bite with a right label that failed (a
wrong action, or the robot slipped) leaves the fork empty.

What the detector says. Its probability is Beta(κ·a, κ·(1−a)) given food on
the fork and Beta(κ·(1−a), κ·a) given an empty fork (a = ``accuracy``, κ =
``concentration``): mean a or 1 − a, the larger κ the closer to it. A report
is drawn by the inverse CDF from a uniform ``u``, so a keyed uniform draw
gives the same report wherever it is drawn.

With a = 2/3 and κ = 3 the two are Beta(2, 1) (pdf 2x, inverse CDF √u) and
Beta(1, 2) (pdf 2(1 − x), inverse CDF 1 − √(1 − u)):

>>> model = ForkReportModel(accuracy=2 / 3, concentration=3.0)
>>> round(model.report(True, 0.25), 6), round(model.report(False, 0.75), 6)
(0.5, 0.5)
>>> round(model.density(0.25, True), 6), round(model.density(0.25, False), 6)
(0.5, 1.5)
>>> model.on_fork(True, 0.4), model.on_fork(True, 0.5), model.on_fork(False, 0.0)
(True, False, False)
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import overload

import numpy as np

from biteask.outputs import BoolArray, FloatArray

__all__ = ["ForkReportModel"]


@dataclass(frozen=True)
class ForkReportModel:
    """The food-on-fork detector's noise, and what a failed bite leaves on the fork.

    ``accuracy`` (in (0, 1)) is the detector's mean report given food (1 −
    it given an empty fork); ``concentration`` (> 0) how tightly reports
    gather around that mean; ``wrong_item_on_fork`` (in [0, 1]) the chance a
    failed bite on a wrong label still holds the wrong item. See the module.
    """

    accuracy: float = 0.8
    concentration: float = 6.0
    wrong_item_on_fork: float = 0.5

    def __post_init__(self) -> None:
        a, k, w = self.accuracy, self.concentration, self.wrong_item_on_fork
        if not (math.isfinite(a) and 0.0 < a < 1.0):
            raise ValueError(f"execution.report.accuracy: must be in (0, 1), got {a}")
        if not (math.isfinite(k) and k > 0.0):
            raise ValueError(f"execution.report.concentration: must be > 0 and finite, got {k}")
        if not (math.isfinite(w) and 0.0 <= w <= 1.0):
            raise ValueError(f"execution.report.wrong_item_on_fork: must be in [0, 1], got {w}")

    def _shapes(self, on_fork: bool | BoolArray) -> tuple[FloatArray, FloatArray]:
        """The Beta's two shape parameters, per element of ``on_fork``."""
        food = np.asarray(on_fork, dtype=bool)
        high = self.concentration * self.accuracy
        low = self.concentration * (1.0 - self.accuracy)
        return np.where(food, high, low), np.where(food, low, high)

    @overload
    def report(self, on_fork: bool, u: float) -> float: ...
    @overload
    def report(self, on_fork: bool | BoolArray, u: FloatArray) -> FloatArray: ...
    @overload
    def report(self, on_fork: BoolArray, u: float | FloatArray) -> FloatArray: ...

    def report(self, on_fork: bool | BoolArray, u: float | FloatArray) -> float | FloatArray:
        """The detector's probability, drawn from the uniform ``u`` in [0, 1) (inverse CDF)."""
        from scipy import stats  # here: every profile reads this module, few draw a report

        a, b = self._shapes(on_fork)
        drawn = np.asarray(stats.beta.ppf(u, a, b), dtype=np.float64)
        return float(drawn) if drawn.ndim == 0 else drawn

    @overload
    def on_fork(self, m1_wrong: bool, u: float) -> bool: ...
    @overload
    def on_fork(self, m1_wrong: bool | BoolArray, u: FloatArray) -> BoolArray: ...
    @overload
    def on_fork(self, m1_wrong: BoolArray, u: float | FloatArray) -> BoolArray: ...

    def on_fork(self, m1_wrong: bool | BoolArray, u: float | FloatArray) -> bool | BoolArray:
        """After a FAILED bite: whether the fork holds food (the wrong item, from ``u``)."""
        held = np.asarray(m1_wrong, dtype=bool) & (np.asarray(u) < self.wrong_item_on_fork)
        return bool(held) if held.ndim == 0 else held

    @overload
    def density(self, report: float, on_fork: bool) -> float: ...
    @overload
    def density(self, report: FloatArray, on_fork: bool | BoolArray) -> FloatArray: ...
    @overload
    def density(self, report: float | FloatArray, on_fork: BoolArray) -> FloatArray: ...

    def density(self, report: float | FloatArray, on_fork: bool | BoolArray) -> float | FloatArray:
        """The Beta pdf of ``report`` given food on the fork (or not): a likelihood for rules."""
        from scipy import stats

        a, b = self._shapes(on_fork)
        pdf = np.asarray(stats.beta.pdf(report, a, b), dtype=np.float64)
        return float(pdf) if pdf.ndim == 0 else pdf
