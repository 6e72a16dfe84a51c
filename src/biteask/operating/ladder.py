"""A rule's knob grid as a ladder of positions, from the least asking value to the most.

An operating point is a position u on the ladder, a real number in
[0, n − 1] for a grid of n values: at an integer u the rule runs at that
value; between two rungs, u = i + w, each *item* runs at rung i + 1 with
probability w and at rung i otherwise (one coin per item, held for all its
attempts). Because the coin is per item, a mix's expected counts on any set
of items are exactly the weighted sum of its two rungs' counts there: a mix
between two grid values reaches the SR that neither value hits alone.

The order is the rule's own (``RuleTags.knob_asks_more``), fixed before any
data is seen: Learn-then-Test needs a fixed order, and the controller needs
"up" to mean "ask more".
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from biteask.outputs import FloatArray, IntArray
from biteask.rules.base import tags_of

__all__ = ["KnobLadder", "item_coins"]


@dataclass(frozen=True)
class KnobLadder:
    """The knob values of one rule, least asking first (``values[0]``), most asking last.

    >>> ladder = KnobLadder("p", (0.0, 0.1, 0.5))
    >>> ladder.split(1.25), ladder.value_at(2.0), ladder.top
    ((1, 0.25), 0.5, 2.0)
    """

    knob: str
    values: tuple[float, ...]

    def __post_init__(self) -> None:
        if not self.values:
            raise ValueError(f"the knob {self.knob!r} has an empty grid")

    @classmethod
    def of(cls, rule_class: type, knob: str, grid: Sequence[float]) -> KnobLadder:
        """The ladder of ``rule_class``'s grid, ordered by the rule's ``knob_asks_more``."""
        ordered = sorted(float(v) for v in grid)
        if tags_of(rule_class).knob_asks_more == "smaller":
            ordered.reverse()
        return cls(knob, tuple(ordered))

    @property
    def top(self) -> float:
        """The most asking position, n − 1."""
        return float(len(self.values) - 1)

    def clip(self, position: float) -> float:
        """``position`` within [0, top]."""
        return min(max(float(position), 0.0), self.top)

    def split(self, position: float) -> tuple[int, float]:
        """The lower rung i and the weight w of rung i + 1 at ``position`` (clipped)."""
        u = self.clip(position)
        lower = min(math.floor(u), len(self.values) - 1)
        weight = u - lower
        return lower, round(weight, 12)

    def value_at(self, position: float) -> float:
        """The knob value at a position; between two rungs, their weighted mean (for reports)."""
        lower, weight = self.split(position)
        if weight == 0.0:
            return self.values[lower]
        return (1.0 - weight) * self.values[lower] + weight * self.values[lower + 1]

    def rungs(self, position: float, coins: FloatArray) -> IntArray:
        """Each item's rung at ``position``: i + 1 where its coin is below w, else i."""
        lower, weight = self.split(position)
        upper = min(lower + 1, len(self.values) - 1)
        rungs: IntArray = np.where(np.asarray(coins) < weight, upper, lower).astype(np.int64)
        return rungs


def item_coins(draws: FloatArray) -> FloatArray:
    """The mixing coin of each item, from the engine's decision draw at its first attempt.

    The draw is a 53-bit uniform number; random's own coin reads its leading
    bits (``draw < p``), so the mix reads its trailing ones: the fraction of
    draw · 2²⁶ is uniform and, for a hash-made draw, independent of the first.

    >>> [round(float(c), 6) for c in item_coins(np.array([0.5, 0.25 + 2.0**-27]))]
    [0.0, 0.5]
    """
    coins: FloatArray = np.mod(np.asarray(draws, dtype=np.float64) * 2.0**26, 1.0)
    return coins
