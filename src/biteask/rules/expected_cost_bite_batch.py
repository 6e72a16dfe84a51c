"""``expected_cost_bite_batch``: expected_cost_bite on the batch of N_batch trials.

:class:`~biteask.rules.expected_cost_bite.ExpectedCostBite` weighs the whole
bite (m1, m2 and, where it can fumble, the robot; Bayes' blame at a retry, the
robot's food-on-fork report) but reads one trial's c* per module.
:class:`~biteask.rules.expected_cost_batch.ExpectedCostBatch` reads the batch
(N_batch trials, 10 by default): its first-attempt P(wrong) is the calibrated
model on the batch's mean top confidence c̄*, with the batch's agreement s*
taken at its word, logit p₁ = a + b · log((100 − c̄*)/c̄*) + log((1 − s*)/s*)
(s* clipped to [0.05, 0.95]), and it acts on the majority answer. This rule is
the two together, nothing added: every formula of ``expected_cost_bite`` with
each module's first-attempt pᵢ read from its batch as ``expected_cost_batch``
reads it. p₂′ (m2's risk before it has answered) stays the calibration mean of
the c*-model, as in ``expected_cost_bite``: the calibration set has one answer
per instance, no batch.

Why: at the high targets first attempts must be told apart, which is where
the batch helped one module at a time (``expected_cost_batch``), and end to
end the blame is where ``expected_cost_bite`` helped; neither rule had both.
No new parameter: the agreement's weight is ``expected_cost_batch``'s (1,
"taken at its word"), the rest is ``expected_cost_bite``'s. ``cost_ratio`` is
its knob, over ``expected_cost``'s grid with its asking end carried down by the
agreement's largest factor (:data:`BATCH_COST_RATIO_GRID`). It costs N_batch
model calls per decision.
Alone on one module (the per-module tables) it is ``expected_cost_batch``.

Worked by hand, at the prior's centre (a = 0, b = 1) and s = 1: m1's batch has
c̄* = 80 and s* = 0.7, so p₁ = 0.25 · 3/7 / (1 + 0.25 · 3/7) = 3/31 = 0.0968
(``expected_cost_bite`` on c* = 80 would read 0.2).
"""

from __future__ import annotations

from biteask.outputs import FloatArray
from biteask.rules.base import RuleTags, TimestepFeatures
from biteask.rules.expected_cost import COST_RATIO_GRID, Model
from biteask.rules.expected_cost_batch import AGREEMENT_CLIP, batch_p
from biteask.rules.expected_cost_bite import ExpectedCostBite

__all__ = ["BATCH_COST_RATIO_GRID", "ExpectedCostBiteBatch"]

#: The largest factor by which a batch's agreement lowers the stated odds of "wrong":
#: a unanimous batch, s* clipped to 0.95, multiplies them by 0.05/0.95 = 1/19.
AGREEMENT_FACTOR = AGREEMENT_CLIP[0] / AGREEMENT_CLIP[1]
#: ``expected_cost``'s grid (whose 0.01 asks all but the surest answers) and below it the
#: same asking end for answers whose unanimous batch divides the risk by 19: 0.01/19,
#: rounded to 0.0005, and the steps between. Without them a unanimous batch never asks,
#: and the rule's most asking value stops short of the high SRs (issue 25's targets).
BATCH_COST_RATIO_GRID: tuple[float, ...] = (
    round(COST_RATIO_GRID[0] * AGREEMENT_FACTOR, 4),
    0.001,
    0.002,
    0.005,
    *COST_RATIO_GRID,
)


class ExpectedCostBiteBatch(ExpectedCostBite):
    """expected_cost_bite with each module's first-attempt risk read from its batch."""

    name = "expected_cost_bite_batch"
    title = "EXPECTED COST (BITE, BATCH)"
    colour = "darkcyan"
    marker = "d"
    tags = RuleTags(
        knob="cost_ratio",
        knob_grid=BATCH_COST_RATIO_GRID,
        knob_asks_more="smaller",
        plans_bite=True,
        fits_bite=True,
        uses_batch=True,
    )

    def first_p(self, model: Model, features: TimestepFeatures) -> FloatArray:
        """P(wrong) of the module's batch majority: c̄* and s* (``expected_cost_batch``)."""
        return batch_p(model, features)

    def first_attempt(self, features: TimestepFeatures) -> FloatArray:
        """Alone on one module: ``expected_cost_batch``'s first-attempt risk."""
        return batch_p(self.fitted_model(), features)
