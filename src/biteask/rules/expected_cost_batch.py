"""``expected_cost_batch``: expected_cost that also reads the batch of N_batch trials.

:class:`~biteask.rules.expected_cost.ExpectedCost` reads one trial's stated
confidence c*. Rules 1b and 2 run the module N_batch times at each timestep
(the paper's batch, 10 by default) and read how the trials agree; this rule
reads both, and acts on the batch's majority answer as Rule 2 does:

* its first-attempt model is ``expected_cost``'s, fitted on the calibration
  set the same way (on c*: the calibration set holds one answer per
  instance), and applied to c̄*, the batch's mean top confidence;
* the batch's agreement s* (the share of trials whose top answer is the
  majority's) is evidence too, taken at its word as the stated confidence
  is: the odds of "wrong" each states multiply from even odds (naive Bayes
  on a 1 : 1 base), logit p₁ = a + b · log((100 − c̄*)/c̄*) + log((1 − s*)/s*),
  s* clipped to [0.05, 0.95] (one trial in N_batch = 10 either way). So a
  batch that agrees more lowers the risk, one split evenly leaves it, and
  only a majority of fewer than half the trials raises it. No weight for it
  can be learned on the calibration set (no batch there); the weight is 1,
  what "taken at its word" means (0.5 and 2 were tried on development seeds
  3000–3039 only: 2 asks more at m1's low targets, 0.5 at its high ones);
* a retry reads ``repeats_failure`` exactly as ``expected_cost`` does.

A confident 90 % answer (stated risk 0.1) whose batch splits 6 : 4 reads
0.069; a unanimous batch (s* = 1, clipped to 0.95) reads 0.0058. It costs
N_batch model calls per decision, as Rules 1b and 2 do. ``cost_ratio`` is
its knob, over the same grid.

>>> from biteask.outputs import Candidate, ModuleOutput
>>> rule = ExpectedCostBatch(cost_ratio=0.05)
>>> rule.model_ = (0.0, 1.0)  # the prior's centre: p = 1 − c/100 before the batch
>>> split = [ModuleOutput((Candidate("tofu", 90.0),))] * 6 + [
...     ModuleOutput((Candidate("egg", 90.0),))] * 4
>>> verdict = rule.decide(split, 0.0)
>>> verdict.queried, round(verdict.quantities["p_wrong"], 4)
(True, 0.069)
>>> unanimous = rule.decide([ModuleOutput((Candidate("tofu", 90.0),))] * 10, 0.0)
>>> unanimous.queried, round(unanimous.quantities["p_wrong"], 4)
(False, 0.0058)
"""

from __future__ import annotations

import numpy as np
from scipy import special

from biteask.outputs import FloatArray
from biteask.rules.base import RuleTags, TimestepFeatures
from biteask.rules.expected_cost import COST_RATIO_GRID, ExpectedCost, Model, first_attempt_p

__all__ = ["AGREEMENT_CLIP", "ExpectedCostBatch", "batch_p"]

#: s* is clipped to this range before its log-odds: one trial in N_batch = 10 either way.
AGREEMENT_CLIP = (0.05, 0.95)


def batch_p(model: Model, features: TimestepFeatures) -> FloatArray:
    """P(wrong) of the batch's majority answer under ``model``: c̄* and the agreement s*."""
    stated = first_attempt_p(model, features.c_bar_star)
    agreement = np.clip(features.s_top, *AGREEMENT_CLIP)
    z = special.logit(stated) + np.log((1.0 - agreement) / agreement)
    p: FloatArray = special.expit(z)
    return p


class ExpectedCostBatch(ExpectedCost):
    """expected_cost on the batch's mean confidence and its agreement (module doc)."""

    name = "expected_cost_batch"
    title = "EXPECTED COST (BATCH)"
    colour = "olivedrab"
    marker = "H"
    tags = RuleTags(
        knob="cost_ratio",
        knob_grid=COST_RATIO_GRID,
        knob_asks_more="smaller",
        uses_batch=True,
    )

    def first_attempt(self, features: TimestepFeatures) -> FloatArray:
        """P(wrong) of the batch's majority answer: c̄* and the agreement s* (module doc)."""
        return batch_p(self.fitted_model(), features)
