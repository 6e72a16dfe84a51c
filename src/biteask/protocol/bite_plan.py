"""Bite rules in the engine: one plan of the first module and the one after it.

A rule tagged ``plans_bite`` weighs the bite as a whole rather than one module
at a time. It decides *the pair*: the pipeline's first module (position
:data:`FIRST`, the paper's m1, which names the food) and the module after it
(position :data:`SECOND`, m2, which picks the acquisition action). Either

* it **plans** (``plan``: the which-module rules): both questions are chosen
  at the first module's turn, from its features and those the second module
  will see at its turn (told the truth or not), and the second module then
  follows the plan; or
* it **decides in turn** (``first`` and ``second``: ``expected_cost_bite``):
  the first module is told whether the second asked about the item before,
  and the second is given the first module's features of this attempt and
  whether its label is the person's (asked, or remembered with memory on).

What a bite rule means for other pipelines:

* **one module** (the per-module tables, a sweep of one module): there is no
  pair; the rule decides that module alone (its ``decide_many``);
* **three modules or more**: the rule plans the pair as above, and every
  later module decides with its own rule (``decide_many``), as any rule
  does. Both modules of the pair must then run a bite rule: a run that gives
  only one of them one is refused (:class:`ValueError`), since the plan would
  decide the other module's question unasked for. (``biteask reproduce`` and
  live sessions refuse bite rules on a pipeline other than the paper's
  before this, as the built-in ones are fitted on m1 and m2 only.)

The engine calls this module through one hook, :meth:`BitePlan.verdicts`.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import TYPE_CHECKING, Any

import numpy as np

from biteask.outputs import BoolArray, FloatArray, IntArray
from biteask.protocol.answer_memory import AnswerMemory
from biteask.protocol.blocks import Block
from biteask.protocol.gather import history
from biteask.rules import TimestepFeatures, Verdicts
from biteask.rules.base import tags_of

if TYPE_CHECKING:  # the engine imports this module
    from biteask.protocol.engine import Stage, _Step

#: The position of the pair's first module (it decides first, and names the food).
FIRST = 0
#: The position of the module after it (the acquisition action): the pair's second.
SECOND = FIRST + 1


class BitePlan:
    """The pair's bite rules in a run of :func:`~biteask.protocol.engine.simulate_runs`.

    ``runs`` are the engine's runs (every run the same modules in the same
    order) and ``memory`` its answer memory: the second module's past
    questions are what the first is told (and planned with).
    """

    def __init__(self, runs: Sequence[Sequence[Stage]], memory: AnswerMemory, n_lanes: int) -> None:
        self.runs, self.memory = runs, memory
        #: Whether the runs have a pair to plan (two modules or more).
        self.has_pair = len(runs[0]) > SECOND
        if self.has_pair:
            for r, run in enumerate(runs):
                first, second = (tags_of(run[k].rule).plans_bite for k in (FIRST, SECOND))
                if first != second:
                    raise ValueError(
                        f"run {r}: a bite rule plans {run[FIRST].spec.name} and "
                        f"{run[SECOND].spec.name} together, but only "
                        f"{run[FIRST if first else SECOND].spec.name} runs one "
                        f"({run[FIRST if first else SECOND].rule.name})"
                    )
        #: The second module's question as planned at the first's turn, per lane (``plan``).
        self.planned = np.zeros(n_lanes, dtype=bool)
        #: A bite rule that decides in turn (``first``, ``second``): the first module's
        #: lanes and features at this timestep, per run (keyed by block start).
        self.turn_context: dict[int, tuple[IntArray, TimestepFeatures]] = {}

    def verdicts(
        self,
        k: int,
        block: Block,
        step: _Step,
        rows: slice,
        feats: TimestepFeatures,
        w: FloatArray,
        informed: BoolArray,
    ) -> Verdicts | None:
        """Stage ``k``'s verdicts on ``block``'s lanes ``rows`` when a bite rule decides them;
        None where the block's own rule decides (not a bite rule, no pair, or past it).

        ``w`` is the predicted workload of every lane of ``step``; ``informed``
        whether the upstream module's label is the person's, per lane of
        ``step`` (for the second module: the first's, asked or remembered).
        """
        if not (self.has_pair and k <= SECOND and tags_of(block.stages[0].rule).plans_bite):
            return None
        return self._planned(k, block, step, rows, feats, w, informed[rows])

    def _planned(
        self,
        k: int,
        block: Block,
        step: _Step,
        rows: slice,
        feats: TimestepFeatures,
        w: FloatArray,
        informed: BoolArray,
    ) -> Verdicts:
        """A bite-planning rule: both questions chosen at m1's turn; m2 follows the plan.

        A rule with ``second`` decides in turn instead (:meth:`_in_turn`).
        """
        lanes = step.lanes[rows]
        planner: Any = block.stages[0].rule  # plan() is not in QueryRule
        if hasattr(planner, "second"):
            return self._in_turn(k, block, step, rows, planner, feats, w[rows], informed)
        if k == SECOND:
            told = block.decide(feats, w[rows], step.run_of[rows])
            return Verdicts(self.planned[lanes], told.quantities)
        peer = self.runs[block.start][SECOND]
        at = (step.inst[rows], np.full(lanes.size, step.t))
        after = peer.after_query if peer.after_query is not None else peer.features
        # m2's history as it will stand at its turn (upstream_asked: as planned for m1);
        # the robot's report after the last failure is the item's, the same as m1 sees.
        asked2 = self.memory.recall(SECOND, step.run_of[rows], step.inst[rows])
        m2, m2_told = (
            f.features.take(at)
            .with_history(history(step.t, asked2, np.full(lanes.size, told), lanes))
            .with_values(fork_report=feats.fork_report)
            for f, told in ((peer.features, False), (after, True))
        )
        ask1, ask2, quantities = planner.plan(feats, m2, m2_told, w[rows])
        self.planned[lanes] = ask2
        return Verdicts(ask1, quantities)

    def _in_turn(
        self,
        k: int,
        block: Block,
        step: _Step,
        rows: slice,
        rule: Any,
        feats: TimestepFeatures,
        w: FloatArray,
        informed: BoolArray,
    ) -> Verdicts:
        """A bite rule that decides in turn: m1 with ``first``, m2 with ``second``.

        m1 is told whether m2 asked about the item before; m2 is given m1's
        features of this timestep (kept per run) and whether m1's label is the
        person's (``informed``: m1 asked, or, with memory on, remembered).
        """
        lanes = step.lanes[rows]
        if k == FIRST:
            m2_asked = self.memory.recall(SECOND, step.run_of[rows], step.inst[rows])
            verdicts: Verdicts = rule.first(feats, w, m2_asked)
            self.turn_context[block.start] = (lanes, feats)
            return verdicts
        m1_lanes, m1 = self.turn_context.pop(block.start)
        assert np.array_equal(m1_lanes, lanes), "m2 decides on the lanes m1 decided on"
        second: Verdicts = rule.second(m1, informed, feats, w)
        return second
