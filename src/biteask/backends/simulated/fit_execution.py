"""The ``[execution]`` table fitted to the robot's own calibration trials (``fit-simulator``).

A recording of a simulated run with an execution table carries the robot's
calibration (:mod:`biteask.record.execution`): right bites, per action,
counted as landed or slipped, each maybe with the robot's food-on-fork
report. Pooled over the recordings:

* **success per action**: ``(landed + 1) / (tried + 2)``, the posterior mean
  under a uniform prior (what the rules read, :meth:`ExecutionTrials.success_rates`),
  with the 95 % interval of that Beta(landed + 1, tried − landed + 1) posterior;
* **the report** (``[execution.report]``), where the trials carry one: the
  simulator's report is Beta(κ·a, κ·(1 − a)) with food on the fork and its
  mirror image without, so ``r`` after a landed bite and ``1 − r`` after a
  slipped one are all Beta(κ·a, κ·(1 − a)); ``accuracy`` a and
  ``concentration`` κ are that Beta's mean and ``a(1 − a)/var − 1`` (the
  method of moments, as :class:`~biteask.calibration.DetectorFit`), each with
  a 95 % interval from :data:`BOOTSTRAPS` seeded bootstrap resamples of the
  trials. ``wrong_item_on_fork`` is not fitted: a right bite never holds a
  wrong item, so these trials say nothing of it (the default is kept).

Per-food rates (``[execution.foods]``) are not fitted: the trials take an
action's foods in turn, too few per food; each action's rate is the mean
over its foods.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass

import numpy as np

from biteask.calibration import ExecutionTrials
from biteask.outputs import FloatArray
from biteask.robot.execution import ExecutionTable
from biteask.robot.fork_report import ForkReportModel

__all__ = ["BOOTSTRAPS", "ExecutionFit", "fit_execution", "pool_trials"]

#: Bootstrap resamples of the report's interval, drawn from a generator of this seed.
BOOTSTRAPS = 400
BOOTSTRAP_SEED = 0


@dataclass(frozen=True)
class Interval:
    """A fitted number with its 95 % interval."""

    value: float
    low: float
    high: float


@dataclass(frozen=True)
class ExecutionFit:
    """The fitted execution table, each number's interval, and the counts behind it."""

    table: ExecutionTable
    actions: Mapping[str, Interval]
    #: action → (landed, tried), pooled over the recordings.
    counts: Mapping[str, tuple[int, int]]
    #: accuracy and concentration of the report (empty: the trials carry no report).
    report: Mapping[str, Interval]
    notes: tuple[str, ...]


def pool_trials(parts: Sequence[ExecutionTrials]) -> ExecutionTrials:
    """Several recordings' trials as one set (every one with reports, or the reports dropped)."""
    reports = None
    if all(p.reports is not None for p in parts):
        reports = np.concatenate([p.reports for p in parts if p.reports is not None])
    return ExecutionTrials(
        tuple(a for p in parts for a in p.actions),
        tuple(f for p in parts for f in p.foods),
        np.concatenate([p.succeeded for p in parts]).astype(bool),
        reports,
    )


def _beta_moments(x: FloatArray) -> tuple[float, float]:
    """(mean, a(1 − a)/var − 1) of ``x``; NaN where the variance does not allow a Beta."""
    mean, var = float(x.mean()), float(x.var())
    if not var > 0.0 or not 0.0 < mean < 1.0:
        return mean, float("nan")
    return mean, mean * (1.0 - mean) / var - 1.0


def _report(trials: ExecutionTrials) -> dict[str, Interval]:
    """accuracy and concentration by moments, with bootstrap intervals (module doc)."""
    assert trials.reports is not None
    x = np.where(trials.succeeded, trials.reports, 1.0 - trials.reports)
    accuracy, concentration = _beta_moments(x)
    if not (0.0 < accuracy < 1.0 and concentration > 0.0):
        return {}
    rng = np.random.default_rng(BOOTSTRAP_SEED)
    draws = np.array([_beta_moments(x[rng.integers(0, x.size, x.size)]) for _ in range(BOOTSTRAPS)])
    out = {}
    for i, (name, value) in enumerate((("accuracy", accuracy), ("concentration", concentration))):
        column = draws[:, i][np.isfinite(draws[:, i])]
        low, high = np.quantile(column, [0.025, 0.975]) if column.size else (value, value)
        out[name] = Interval(value, float(low), float(high))
    return out


def fit_execution(parts: Sequence[ExecutionTrials]) -> ExecutionFit:
    """The ``[execution]`` table of the module docstring, from the recordings' trials."""
    trials = pool_trials(parts)
    names = np.array(trials.actions, dtype=object)
    # Imported here, not at the top: scipy.stats costs ~1 s of every CLI start.
    from scipy import stats

    actions: dict[str, Interval] = {}
    counts: dict[str, tuple[int, int]] = {}
    for action in dict.fromkeys(trials.actions):
        landed = trials.succeeded[names == action]
        k, n = int(landed.sum()), int(landed.size)
        posterior = stats.beta(k + 1, n - k + 1)
        low, high = (float(q) for q in posterior.ppf([0.025, 0.975]))
        actions[action] = Interval((k + 1) / (n + 2), low, high)
        counts[action] = (k, n)
    notes = [
        "execution.foods: not fitted (the trials take an action's foods in turn, too few "
        "per food); each action's rate is the mean over its foods"
    ]
    report = _report(trials) if trials.reports is not None else {}
    model = None
    if report:
        model = ForkReportModel(
            round(report["accuracy"].value, 3), round(report["concentration"].value, 3)
        )
        notes.append(
            "execution.report.wrong_item_on_fork: not fitted (a right bite never holds a "
            f"wrong item); kept the default {model.wrong_item_on_fork:g}"
        )
    elif trials.reports is None:
        notes.append("execution.report: not fitted (the trials carry no food-on-fork report)")
    else:
        notes.append("execution.report: not fitted (the reports do not spread as a Beta)")
    rates = {a: round(i.value, 3) for a, i in actions.items()}
    return ExecutionFit(ExecutionTable(rates, {}, model), actions, counts, report, tuple(notes))
