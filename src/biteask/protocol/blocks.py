"""Which runs of one stage decide in one call: blocks of consecutive runs.

The engine runs many runs in lockstep, lane ``r · n_dishes + d`` for dish d
of run r; the runs of a stage are cut into :class:`Block` s, each deciding in
one ``decide_many`` call on its lanes. Runs of one rule that differ only in ε
share a block when the rule is tagged ``epsilon_elementwise``; runs that differ
only in the rule's own knob (random's p) when it is tagged ``knob_elementwise``.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

import numpy as np

from biteask.outputs import BoolArray, FloatArray, IntArray
from biteask.rules import TimestepFeatures, Verdicts
from biteask.rules.base import tags_of
from biteask.rules.runtime import decide_checked

if TYPE_CHECKING:  # the engine imports this module
    from biteask.protocol.engine import Stage


# A rule class whose decide_many takes ``epsilon=`` and reads ε only in
# elementwise comparisons (w < ε, G > w·ε) says so with the tag
# ``epsilon_elementwise``: runs of it that differ only in ε decide in one call,
# given a per-lane ε array. tests/test_study_engine.py (and check_rule) hold
# such merged runs equal, bit for bit, to separate runs.
def merge_key(stage: Stage) -> tuple[object, ...] | None:
    """Stages with the same key may share one decide call (None: never merged)."""
    rule = stage.rule
    tags = tags_of(rule)
    if tags.knob_elementwise and tags.knob is not None:
        # The rule's one parameter is its knob (random's p): nothing else to match.
        return (type(rule), tags.knob, id(stage.features), id(stage.after_query))
    if not tags.epsilon_elementwise or rule.epsilon is None:
        return None
    intervals = getattr(rule, "intervals_", None)
    return (type(rule), intervals, id(stage.features), id(stage.after_query))


def _knob(stage: Stage) -> str:
    """The keyword a merged block passes its per-lane values under: ``epsilon`` or the knob."""
    tags = tags_of(stage.rule)
    if tags.knob_elementwise and tags.knob is not None:
        return tags.knob
    return "epsilon"


@dataclass
class Block:
    """Consecutive runs that decide together in one stage: runs ``start`` … ``stop − 1``."""

    start: int
    stop: int
    stages: list[Stage]
    #: The ε (or knob value) of each run (merged blocks only: the first rule decides for
    #: all, given them).
    epsilons: FloatArray | None = None
    #: The keyword ``epsilons`` are given under (``epsilon``, or the rule's knob).
    knob: str = "epsilon"

    @classmethod
    def group(cls, stages: Sequence[Stage]) -> list[Block]:
        """Split one stage of every run into blocks of mergeable consecutive runs."""
        blocks: list[Block] = []
        for r, stage in enumerate(stages):
            key = merge_key(stage)
            last = blocks[-1] if blocks else None
            if last is not None and key is not None and merge_key(last.stages[0]) == key:
                last.stop = r + 1
                last.stages.append(stage)
            else:
                blocks.append(cls(r, r + 1, [stage]))
        for block in blocks:
            if len(block.stages) > 1:
                block.knob = _knob(block.stages[0])
                block.epsilons = np.array(
                    [getattr(s.rule, block.knob) for s in block.stages], dtype=np.float64
                )
        return blocks

    @property
    def uses_batch(self) -> bool:
        return tags_of(self.stages[0].rule).uses_batch

    def decide(self, features: TimestepFeatures, workload: FloatArray, runs: IntArray) -> Verdicts:
        """Verdicts of this block's lanes (``runs``: the run index of each lane)."""
        rule = self.stages[0].rule
        # Read-only inputs, verdicts checked: a bad rule is named here (biteask.rules.runtime).
        if self.epsilons is None:
            return decide_checked(rule, features, workload)
        # Each lane is given its run's ε (or knob value); the rule's arithmetic is
        # elementwise, so every lane decides as its run's rule would.
        values = self.epsilons[runs - self.start]
        return decide_checked(rule, features, workload, values, self.knob)


def tell_steered(
    blocks: Sequence[Sequence[Block]], edges: Sequence[IntArray], lanes: IntArray, failed: BoolArray
) -> None:
    """Tell each steered rule (tag ``steered``) its lanes' outcomes this timestep.

    ``blocks[k]`` are stage k's blocks, ``edges[k]`` where their lanes begin
    (and the last ends); ``failed`` is per lane of ``lanes``, sorted.
    """
    for stage_blocks, stage_edges in zip(blocks, edges, strict=True):
        bounds = np.searchsorted(lanes, stage_edges)
        for b, block in enumerate(stage_blocks):
            lo, hi = int(bounds[b]), int(bounds[b + 1])
            rule: Any = block.stages[0].rule
            if lo < hi and tags_of(rule).steered:
                rule.observe(failed[lo:hi])
