"""The robot's own calibration: right bites carried out and counted, per action.

A rule that blames the robot for a failed bite needs the robot's success on a
*right* bite, and a rule must not read it from the simulator's
``[execution]`` table. So, beside the modules' calibration sets (Section
II-A), the robot gets one of its own, the way the published rates were
measured (Sundaresan et al. 2022 skewered 69 times and counted): with an
execution table in force, the protocol carries out
:data:`TRIALS_PER_ACTION` right bites per action of the catalog, the foods
of that action taken in turn, and counts which were acquired. A rule reads
the counts (:attr:`biteask.calibration.CalibrationData.executions`) and
estimates each action's success as the posterior mean under a uniform prior,
(successes + 1) / (trials + 2).

With a report model (``[execution.report]``, :mod:`biteask.robot.fork_report`)
each trial also keeps the robot's food-on-fork report: food is on the fork
where the bite landed, not where it slipped. From those a rule learns how the
detector reads a full and an empty fork (:class:`DetectorFit`: a Beta
distribution of each, by the method of moments), never from the profile.

The draws are keyed by (seed, :data:`TRIALS_STREAM` or :data:`REPORT_STREAM`,
action, trial), so they take nothing from the run's generator: a profile
without the table draws exactly what it drew before, and has no trials.

>>> from biteask.foods import default_catalog
>>> from biteask.robot.execution import ExecutionTable
>>> trials = draw_execution_trials(ExecutionTable({"skewer": 0.0}), default_catalog(), 0)
>>> rates = trials.success_rates()
>>> round(rates["skewer"], 4), rates["scoop"]  # none of 30 skewers lands; every scoop does
(0.0312, 0.96875)
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy import stats

from biteask.foods import FoodCatalog
from biteask.outputs import BoolArray, FloatArray
from biteask.robot.execution import ExecutionTable, success_probability
from biteask.rules.reference import decision_draws, item_key

__all__ = [
    "REPORT_STREAM",
    "TRIALS_PER_ACTION",
    "TRIALS_STREAM",
    "DetectorFit",
    "ExecutionTrials",
    "draw_execution_trials",
]

#: Right bites carried out per action (the cited skewering study counted 69).
TRIALS_PER_ACTION = 30
#: The name of the trials' draw stream (not a module name: no module's draws are shared).
TRIALS_STREAM = "<execution-calibration>"
#: The stream of the trials' food-on-fork reports.
REPORT_STREAM = "<execution-calibration-report>"
#: Reports are kept this far inside (0, 1) where a density is read.
REPORT_EDGE = 1e-6


@dataclass(frozen=True)
class DetectorFit:
    """How the food-on-fork detector reads a full fork and an empty one: Beta(a, b) each.

    Fitted by the method of moments on the robot's own trials (module doc).
    ``likelihood_ratio(r, q)`` is how much a report r after a failed bite
    favours "the first module's label was wrong" over "it was right": a wrong
    label leaves food on the fork with probability q (the wrong item was
    picked up), a right one whose bite failed leaves the fork empty, so the
    ratio is q · f_full(r)/f_empty(r) + (1 − q).

    >>> fit = DetectorFit((8.0, 2.0), (2.0, 8.0))
    >>> [round(float(fit.likelihood_ratio(np.array([r]), 0.5)[0]), 4) for r in (0.6, 0.5, 0.1)]
    [6.1953, 1.0, 0.5]
    """

    full: tuple[float, float]
    empty: tuple[float, float]

    @classmethod
    def of(cls, reports: FloatArray, on_fork: BoolArray) -> DetectorFit | None:
        """The fit on ``reports`` (full where ``on_fork``); None without two distinct of each."""
        pairs = []
        for kind in (on_fork, ~on_fork):
            values = reports[kind & np.isfinite(reports)]
            if values.size < 2:
                return None
            mean, var = float(values.mean()), float(values.var())
            if not var > 0.0 or not 0.0 < mean < 1.0:
                return None
            common = mean * (1.0 - mean) / var - 1.0
            if not common > 0.0:
                return None
            pairs.append((mean * common, (1.0 - mean) * common))
        return cls(pairs[0], pairs[1])

    def likelihood_ratio(self, reports: FloatArray, wrong_item_on_fork: float) -> FloatArray:
        """q · f_full(r)/f_empty(r) + (1 − q) per report; 1 where there is none (NaN)."""
        known = np.isfinite(reports)
        r = np.clip(np.where(known, reports, 0.5), REPORT_EDGE, 1.0 - REPORT_EDGE)
        log_ratio = stats.beta.logpdf(r, *self.full) - stats.beta.logpdf(r, *self.empty)
        ratio = np.exp(np.clip(log_ratio, -700.0, 700.0))
        q = wrong_item_on_fork
        out: FloatArray = np.where(known, q * ratio + (1.0 - q), 1.0)
        return out


@dataclass(frozen=True)
class ExecutionTrials:
    """Right bites the robot carried out: each one's action and food, and whether it landed."""

    actions: tuple[str, ...]
    foods: tuple[str, ...]
    succeeded: BoolArray
    #: Each trial's food-on-fork report (None: the robot reports none).
    reports: FloatArray | None = None

    def __post_init__(self) -> None:
        if not len(self.actions) == len(self.foods) == self.succeeded.size:
            raise ValueError("every execution trial needs an action, a food and an outcome")
        if self.reports is not None and self.reports.shape != self.succeeded.shape:
            raise ValueError("every execution trial needs its report, or none has one")

    def detector(self) -> DetectorFit | None:
        """How the detector reads a full and an empty fork, from these trials (or None)."""
        return None if self.reports is None else DetectorFit.of(self.reports, self.succeeded)

    def success_rates(self) -> dict[str, float]:
        """Per action tried: (successes + 1) / (trials + 2), the posterior mean (module doc)."""
        actions = np.array(self.actions, dtype=object)
        rates: dict[str, float] = {}
        for action in dict.fromkeys(self.actions):
            landed = self.succeeded[actions == action]
            rates[action] = (float(landed.sum()) + 1.0) / (landed.size + 2.0)
        return rates


def draw_execution_trials(
    table: ExecutionTable,
    catalog: FoodCatalog,
    seed: int,
    per_action: int = TRIALS_PER_ACTION,
) -> ExecutionTrials:
    """``per_action`` right bites per action of ``catalog`` under ``table`` (module doc).

    An action no food of the catalog takes is not tried.
    """
    actions: list[str] = []
    foods: list[str] = []
    for action in catalog.actions:
        taking = [food for food, its in catalog.food_actions.items() if its == action]
        for trial in range(per_action if taking else 0):
            actions.append(action)
            foods.append(taking[trial % len(taking)])
    keys = np.array(
        [item_key(seed, TRIALS_STREAM, a, str(i)) for i, a in enumerate(actions)], dtype=np.uint64
    )
    draws = decision_draws(keys, 1)[:, 0] if keys.size else np.zeros(0)
    success = np.array(
        [success_probability(table, a, f, 1.0) for a, f in zip(actions, foods, strict=True)]
    )
    succeeded: BoolArray = draws < success
    reports = None
    if table.report is not None and keys.size:
        keyed = [item_key(seed, REPORT_STREAM, a, str(i)) for i, a in enumerate(actions)]
        u = decision_draws(np.array(keyed, dtype=np.uint64), 1)[:, 0]
        reports = table.report.report(succeeded, u)
    return ExecutionTrials(tuple(actions), tuple(foods), succeeded, reports)
