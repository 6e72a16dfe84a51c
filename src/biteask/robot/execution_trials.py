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

The draws are keyed by (seed, :data:`TRIALS_STREAM`, action, trial), so they
take nothing from the run's generator: a profile without the table draws
exactly what it drew before, and has no trials.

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

from biteask.foods import FoodCatalog
from biteask.outputs import BoolArray
from biteask.robot.execution import ExecutionTable, success_probability
from biteask.rules.reference import decision_draws, item_key

__all__ = ["TRIALS_PER_ACTION", "TRIALS_STREAM", "ExecutionTrials", "draw_execution_trials"]

#: Right bites carried out per action (the cited skewering study counted 69).
TRIALS_PER_ACTION = 30
#: The name of the trials' draw stream (not a module name: no module's draws are shared).
TRIALS_STREAM = "<execution-calibration>"


@dataclass(frozen=True)
class ExecutionTrials:
    """Right bites the robot carried out: each one's action and food, and whether it landed."""

    actions: tuple[str, ...]
    foods: tuple[str, ...]
    succeeded: BoolArray

    def __post_init__(self) -> None:
        if not len(self.actions) == len(self.foods) == self.succeeded.size:
            raise ValueError("every execution trial needs an action, a food and an outcome")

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
    return ExecutionTrials(tuple(actions), tuple(foods), succeeded)
