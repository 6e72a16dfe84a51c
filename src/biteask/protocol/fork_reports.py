"""The robot's food-on-fork report in the offline engine: what a rule may hear after a failure.

With a simulator profile's ``[execution.report]`` table (a
:class:`~biteask.robot.fork_report.ForkReportModel`), every failed timestep
of an end-to-end run gets a report, drawn from the model: the fork holds food
only where the first stage's answer was acted on and wrong at that timestep
(the robot acquired the wrong item) and the ``"<fork-on>"`` draw is below
``wrong_item_on_fork``; the report is the Beta inverse CDF of the
``"<fork-report>"`` draw, given that. A rule sees it as ``fork_report``: the
report after the item's last failed attempt (NaN at a first attempt; None
without a report table, :class:`~biteask.rules.TimestepFeatures`).

As slips (:mod:`biteask.protocol.slips`), both draws of (dish, item,
timestep) are their own streams, a stable hash of the run's seed, the stream
name, the dish and the item (:func:`~biteask.rules.reference.module_draws`):
they do not depend on the chunk, lane, run or worker, take nothing from the
run's generator, and a profile without the table draws exactly what it drew
before. Reports apply end to end only, where a whole bite is carried out.
"""

from __future__ import annotations

from dataclasses import dataclass, replace
from typing import TYPE_CHECKING

import numpy as np

from biteask.outputs import BoolArray, FloatArray, IntArray
from biteask.robot.execution import ExecutionTable
from biteask.robot.fork_report import ForkReportModel
from biteask.rules.reference import module_draws

if TYPE_CHECKING:
    from biteask.protocol.samples import SplitFeatures, SplitSamples

__all__ = ["FORK_ON_STREAM", "FORK_REPORT_STREAM", "ForkDraws", "ForkLog", "with_fork_reports"]

#: The stream of the draw of whether a failed bite on a wrong label holds that item.
FORK_ON_STREAM = "<fork-on>"
#: The stream of the uniform the report is drawn from (by the Beta's inverse CDF).
FORK_REPORT_STREAM = "<fork-report>"


@dataclass(frozen=True)
class ForkDraws:
    """The report model and its two keyed uniforms per instance and timestep, ``(n, T)``."""

    model: ForkReportModel
    on: FloatArray
    report: FloatArray

    @classmethod
    def keyed(
        cls, model: ForkReportModel, seed: int, dishes: list[str], items: list[str], T: int
    ) -> ForkDraws:
        """The draws of instances (their dish and item id), keyed by (seed, stream, dish, item)."""
        on = module_draws(seed, FORK_ON_STREAM, dishes, items, T)
        return cls(model, on, module_draws(seed, FORK_REPORT_STREAM, dishes, items, T))

    def reports(self, inst: IntArray, t: int, m1_wrong: BoolArray) -> FloatArray:
        """The reports after failed bites of instances ``inst`` at timestep ``t`` (0-based)."""
        on_fork = self.model.on_fork(m1_wrong, self.on[inst, t])
        return self.model.report(on_fork, self.report[inst, t])


def with_fork_reports(
    features: SplitFeatures, samples: SplitSamples, table: ExecutionTable | None, seed: int
) -> SplitFeatures:
    """``features`` with their report draws (unchanged without a report table)."""
    if table is None or table.report is None:
        return features
    steps = samples.told[0].settings.max_timesteps
    dishes = [image.dish for image in samples.instances]
    items = [image.instance_id for image in samples.instances]
    return replace(features, fork=ForkDraws.keyed(table.report, seed, dishes, items, steps))


class ForkLog:
    """The engine's reports: per lane, the report after the current item's last failed attempt.

    With ``keep_tables`` it also keeps every report with where it was drawn
    (lanes, position, 1-based timestep), for the decision tables (:meth:`marks`).
    """

    def __init__(self, draws: ForkDraws | None, n_lanes: int, keep_tables: bool = False) -> None:
        self.draws = draws
        self.last: FloatArray = np.full(n_lanes if draws is not None else 0, np.nan)
        self.keep_tables = keep_tables
        #: ``(lanes, position, timestep, reports)`` of every failed timestep, for the tables.
        self.drawn: list[tuple[IntArray, int, int, FloatArray]] = []

    def start(self, lanes: IntArray) -> None:
        """A new item on ``lanes``: no report yet (NaN at its first attempt)."""
        if self.draws is not None:
            self.last[lanes] = np.nan

    def note(
        self,
        lanes: IntArray,
        inst: IntArray,
        pt: tuple[int, int],
        failed: BoolArray,
        m1_wrong: BoolArray,
    ) -> None:
        """After timestep ``t`` of position ``p`` (``pt``, t 0-based): each failed lane's report.

        ``m1_wrong``: per lane, stage 0 acted on a wrong answer at that timestep.
        """
        p, t = pt
        if self.draws is not None and failed.any():
            reports = self.draws.reports(inst[failed], t, m1_wrong[failed])
            self.last[lanes[failed]] = reports
            if self.keep_tables:
                self.drawn.append((lanes[failed], p, t + 1, reports))

    def at(self, lanes: IntArray) -> FloatArray | None:
        """``fork_report`` of ``lanes`` (a copy), or None without a report table."""
        return None if self.draws is None else self.last[lanes]

    def marks(self, lane: IntArray, position: IntArray, timestep: IntArray) -> FloatArray | None:
        """Per decision row, the report after its timestep (NaN where the bite landed)."""
        if self.draws is None:
            return None
        marked: FloatArray = np.full(lane.size, np.nan)
        for lanes, p, t, reports in self.drawn:
            rows = np.isin(lane, lanes) & (position == p) & (timestep == t)
            # The engine's lanes are ascending: each row's report is found by bisection.
            marked[rows] = reports[np.searchsorted(lanes, lane[rows])]
        return marked
