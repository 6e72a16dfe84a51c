"""The robot's own calibration: right bites carried out and counted, per action.

A rule that blames the robot for a failed bite needs the robot's success on a
*right* bite, and a rule must not read it from the simulator's
``[execution]`` table. So, beside the modules' calibration sets (Section
II-A), the robot gets one of its own, the way the published rates were
measured (Sundaresan et al. 2022 skewered 69 times and counted): with an
execution table in force, the protocol carries out
:data:`TRIALS_PER_ACTION` right bites per action of the catalog, the foods
of that action taken in turn, and counts which were acquired. A rule reads
the counts (:class:`~biteask.calibration.ExecutionTrials`, in
:attr:`biteask.calibration.CalibrationData.executions`) and
estimates each action's success as the posterior mean under a uniform prior,
(successes + 1) / (trials + 2).

With a report model (``[execution.report]``, :mod:`biteask.robot.fork_report`)
each trial also keeps the robot's food-on-fork report: food is on the fork
where the bite landed, not where it slipped. From those a rule learns how the
detector reads a full and an empty fork (:class:`~biteask.calibration.DetectorFit`: a Beta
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

import numpy as np

from biteask.calibration import ExecutionTrials
from biteask.foods import FoodCatalog
from biteask.outputs import BoolArray
from biteask.robot.execution import ExecutionTable, success_probability
from biteask.rules.reference import decision_draws, item_key

__all__ = ["REPORT_STREAM", "TRIALS_PER_ACTION", "TRIALS_STREAM", "draw_execution_trials"]

#: Right bites carried out per action (the cited skewering study counted 69).
TRIALS_PER_ACTION = 30
#: The name of the trials' draw stream (not a module name: no module's draws are shared).
TRIALS_STREAM = "<execution-calibration>"
#: The stream of the trials' food-on-fork reports.
REPORT_STREAM = "<execution-calibration-report>"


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
