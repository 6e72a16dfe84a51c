"""Execution in the offline engine: a right bite that the robot fumbles.

With a simulator profile's ``[execution]`` table (:mod:`biteask.robot.execution`),
a timestep where every module asked or was right — the bite the robot then
carries out is the right one — **slips** with probability
``1 − success(action, food)`` of the item's true food and action. The robot
sees only a failed bite: the item is retried at the next timestep exactly as
after a wrong one, and no rule is told why (the mark is the engine's and the
decision log's, never a feature).

The draw of (dish, item, timestep) is its own stream: a stable hash of the
run's seed, the stream name :data:`SLIP_STREAM`, the dish and the item
(:func:`~biteask.rules.reference.module_draws`), so it does not depend on
the chunk, lane, run or worker, and takes nothing from the run's generator: a
profile without the table draws exactly what it drew before. Slips apply end
to end only, where a whole bite is carried out; a module simulated alone
(Tables I and II) is judged on its own answer.
"""

from __future__ import annotations

from dataclasses import replace
from typing import TYPE_CHECKING

import numpy as np

from biteask.outputs import BoolArray, IntArray
from biteask.robot.execution import ExecutionTable, success_probability
from biteask.rules.reference import module_draws

if TYPE_CHECKING:
    from biteask.protocol.samples import SplitFeatures, SplitSamples

__all__ = ["SLIP_STREAM", "SlipLog", "slip_array", "with_slips"]

#: The name of the slips' draw stream (not a module name: no module's draws are shared).
SLIP_STREAM = "<execution>"


def slip_array(
    table: ExecutionTable, samples: SplitSamples, seed: int, timesteps: int
) -> BoolArray:
    """Per instance and timestep, ``(n, T)``: whether a right bite there would slip."""
    instances = samples.instances
    draws = module_draws(
        seed,
        SLIP_STREAM,
        [image.dish for image in instances],
        [image.instance_id for image in instances],
        timesteps,
    )
    success = np.array(
        [
            success_probability(table, image.target.action, image.target.label, 1.0)
            for image in instances
        ],
        dtype=np.float64,
    )
    slips: BoolArray = draws >= success[:, None]
    return slips


def with_slips(
    features: SplitFeatures, samples: SplitSamples, table: ExecutionTable | None, seed: int
) -> SplitFeatures:
    """``features`` with their slips (unchanged without a table)."""
    if table is None:
        return features
    steps = samples.told[0].settings.max_timesteps
    return replace(features, slips=slip_array(table, samples, seed, steps))


class SlipLog:
    """The engine's slips: which lanes slipped at each step, and (for tables) where."""

    def __init__(self, slips: BoolArray | None, keep_tables: bool) -> None:
        self.slips = slips
        self.rows: list[BoolArray] = []
        #: ``(lane, position, timestep)`` of every slip, for the decision tables.
        self.at: list[tuple[IntArray, int, int]] = []
        self.keep_tables = keep_tables

    @property
    def enabled(self) -> bool:
        """Whether an execution table is in force."""
        return self.slips is not None

    def apply(self, done: BoolArray, lanes: IntArray, inst: IntArray, p: int, t: int) -> BoolArray:
        """``done`` without the bites that slipped at timestep ``t`` (0-based) of position ``p``."""
        if self.slips is None:
            return done
        slipped: BoolArray = done & self.slips[inst, t]
        self.rows.append(slipped)
        if self.keep_tables and slipped.any():
            self.at.append((lanes[slipped], p, t + 1))
        landed: BoolArray = done & ~slipped
        return landed

    def marks(self, lane: IntArray, position: IntArray, timestep: IntArray) -> BoolArray | None:
        """Per decision row (its lane, position and 1-based timestep), whether it slipped."""
        if self.slips is None:
            return None
        marked: BoolArray = np.zeros(lane.size, dtype=bool)
        for lanes, p, t in self.at:
            marked |= np.isin(lane, lanes) & (position == p) & (timestep == t)
        return marked
