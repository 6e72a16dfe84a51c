"""``expected_cost_bite``: expected_cost planned for the whole bite (end to end).

End to end a bite fails if either module acts and is wrong, and after a
failed attempt :class:`~biteask.rules.expected_cost.ExpectedCost` on each
module takes *its own* answer to be wrong again with probability about
``persistence`` — so both modules ask at a retry, though one of them was
usually right. This rule plans both questions at m1's turn (as
``which_module`` does) with both modules' models:

* p₁, p₂: each module's first-attempt P(wrong) from its own c* (the same
  logistic model and prior as ``expected_cost``, fitted on each module's
  calibration set; m2's read on its confidence after hearing the true label
  when m1 asks);
* at a retry (``failures ≥ 1``) the failure is blamed by Bayes:
  P(module i was wrong | the bite failed) = pᵢ / (1 − (1 − p₁)(1 − p₂)), and
  1 for a module when only the *other* one asked about this item before (a
  module that asked was told the truth, so the other was wrong); the failure
  persists with ``persistence``: rᵢ = persistence · blameᵢ + (1 −
  persistence) · pᵢ. At a first attempt rᵢ = pᵢ;
* it asks the set S ⊆ {m1, m2} of least expected cost

      J(S) = cost_ratio · (1 + w) · |S| + P(the bite fails | S),
      P(fails | S) = 1 − ∏_{i ∉ S} (1 − rᵢ),

  ties to fewer questions: one failed attempt costs 1, a question
  ``cost_ratio`` when fresh, as in ``expected_cost``. So at a retry it asks
  the module more likely at fault, and both only when the other's risk alone
  is worth a question.

Alone on one module (the per-module tables) it is ``expected_cost``.
``cost_ratio`` is its knob, swept over the same grid.
"""

from __future__ import annotations

from typing import Self

import numpy as np

from biteask.calibration import CalibrationData
from biteask.errors import BiteaskInputError
from biteask.outputs import BoolArray, FloatArray
from biteask.rules.base import NotFittedError, RuleTags, TimestepFeatures
from biteask.rules.expected_cost import COST_RATIO_GRID, ExpectedCost, first_attempt_p, fit_model
from biteask.spec import M1, M2, Module, module_named

#: (ask m1, ask m2), fewer questions first (argmin keeps the first of a tie).
OPTIONS: tuple[tuple[bool, bool], ...] = (
    (False, False),
    (True, False),
    (False, True),
    (True, True),
)
Model = tuple[float, float, float, float]


def _model(data: CalibrationData, module: Module, prior_strength: float) -> Model:
    calibration = data.of(module)
    c = np.asarray(calibration.outputs.top_confidences, dtype=np.float64)
    return fit_model(c, ~np.asarray(calibration.identified, dtype=bool), prior_strength)


def blamed(
    p1: FloatArray, p2: FloatArray, asked1: BoolArray, asked2: BoolArray
) -> tuple[FloatArray, FloatArray]:
    """P(each module was wrong | the bite failed), per lane (module doc).

    m1 wrong with 0.1, m2 with 0.4: the bite fails with 1 − 0.9 · 0.6 = 0.46,
    so m1 is to blame with 0.1/0.46, m2 with 0.4/0.46; once m2 has asked, m1.

    >>> no, yes = np.array([False]), np.array([True])
    >>> [round(float(b[0]), 4) for b in blamed(np.array([0.1]), np.array([0.4]), no, no)]
    [0.2174, 0.8696]
    >>> [float(b[0]) for b in blamed(np.array([0.1]), np.array([0.4]), no, yes)]
    [1.0, 0.4]
    """
    fails = 1.0 - (1.0 - p1) * (1.0 - p2)
    only1, only2 = asked1 & ~asked2, asked2 & ~asked1
    b1: FloatArray = np.where(only2, 1.0, np.where(only1, p1, np.minimum(1.0, p1 / fails)))
    b2: FloatArray = np.where(only1, 1.0, np.where(only2, p2, np.minimum(1.0, p2 / fails)))
    return b1, b2


class ExpectedCostBite(ExpectedCost):
    """expected_cost with both modules' questions planned at m1's turn (module doc)."""

    name = "expected_cost_bite"
    title = "EXPECTED COST (BITE)"
    colour = "tab:brown"
    marker = "X"
    tags = RuleTags(knob="cost_ratio", knob_grid=COST_RATIO_GRID, plans_bite=True, fits_bite=True)
    #: Both modules' models, (m1's, m2's).
    models_: tuple[Model, Model]

    def __init__(
        self,
        cost_ratio: float = 0.2,
        persistence: float = 0.8,
        prior_strength: float = 2.0,
        workload_weight: float = 1.0,
    ) -> None:
        super().__init__(cost_ratio, persistence, prior_strength)
        if isinstance(workload_weight, bool) or not isinstance(workload_weight, int | float):
            raise BiteaskInputError("workload_weight", f"must be a number, got {workload_weight!r}")
        if not workload_weight >= 0:
            raise BiteaskInputError("workload_weight", f"must be >= 0, got {workload_weight!r}")
        self.workload_weight = float(workload_weight)

    def fit_bite(self, calibration: CalibrationData, module: Module | str) -> Self:
        """Both modules' models; this instance decides alone with its own module's."""
        self.models_ = (
            _model(calibration, M1, self.prior_strength),
            _model(calibration, M2, self.prior_strength),
        )
        self.model_ = self.models_[0] if module_named(module) is M1 else self.models_[1]
        return self

    def risks(
        self, m1: TimestepFeatures, m2: TimestepFeatures, m2_told: TimestepFeatures
    ) -> tuple[FloatArray, FloatArray, FloatArray]:
        """(r₁, r₂, r₂ after an m1 question): each module's P(wrong) now (module doc)."""
        try:
            model1, model2 = self.models_
        except AttributeError:
            raise NotFittedError(f"{self.name} is not fitted: call fit_bite first") from None
        p1, p2, p2_told = (
            first_attempt_p(model, f.c_star)
            for model, f in ((model1, m1), (model2, m2), (model2, m2_told))
        )
        if m1.failures is None:
            return p1, p2, p2_told
        none = np.zeros(p1.shape, dtype=bool)
        asked1 = none if m1.asked is None else m1.asked
        asked2 = none if m2.asked is None else m2.asked
        b1, b2 = blamed(p1, p2, asked1, asked2)
        retry, keep = m1.failures >= 1, self.persistence
        r1 = np.where(retry, keep * b1 + (1 - keep) * p1, p1)
        r2 = np.where(retry, keep * b2 + (1 - keep) * p2, p2)
        r2_told = np.where(retry, keep * b2 + (1 - keep) * p2_told, p2_told)
        return r1, r2, r2_told

    def plan(
        self,
        m1: TimestepFeatures,
        m2: TimestepFeatures,
        m2_told: TimestepFeatures,
        workload: FloatArray,
    ) -> tuple[BoolArray, BoolArray, dict[str, FloatArray]]:
        """Both modules' questions for one timestep: the S of least J (module doc)."""
        r1, r2, r2_told = self.risks(m1, m2, m2_told)
        ask = self.cost_ratio * (1.0 + self.workload_weight * workload)
        costs = np.stack(
            [
                np.round(
                    ask * (a1 + a2)
                    + 1.0
                    - (1.0 if a1 else 1.0 - r1) * (1.0 if a2 else 1.0 - (r2_told if a1 else r2)),
                    12,
                )
                for a1, a2 in OPTIONS
            ]
        )
        best = np.argmin(costs, axis=0)
        chosen = np.array(OPTIONS)[best]
        quantities = {
            "c_star": m1.c_star,
            "p_wrong": r1,
            "p_wrong_m2": r2,
            "cost_ask": ask,
            "J": costs[best, np.arange(best.size)],
            "option": best.astype(np.float64),
            "cost_ratio": np.full(workload.shape, self.cost_ratio),
            **self.common(workload),
        }
        return chosen[:, 0], chosen[:, 1], quantities
