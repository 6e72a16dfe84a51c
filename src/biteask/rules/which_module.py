"""Choosing which module to ask (beyond the paper): exact enumeration of one bite's questions.

After modular-query (HRI 2026), a bite's questions are chosen to minimise

    J(S) = w · Σ_{k ∈ S} cost_k + (1 − w) · (1 − P(success | S)),

over S ⊆ {m1, m2}: ask none, m1, m2 or both. w is the predicted workload
of the timestep's first question (what the engine gives m1's rule); cost_k
is what question k adds to the workload (Δ_label = 0.15 for m1, Δ_action =
0.10 for m2, the workload model's increments); success is expected under the
models' confidences: a module that asks is right (a query always succeeds),
one that acts is right with probability c*/100, and m2 after an m1 question
hears the true label (its confidence on the true label). The bite succeeds
when both are right: P = P1 · P2. Four options, so exact enumeration; ties go
to fewer questions.

Alone on one module (``biteask reproduce``'s per-module tables), the same
objective with one module: ask iff w · cost < (1 − w) · (1 − c*/100).

Two restrictions of the same objective to compare with:

* :class:`AskBoth` — either no question or both (never one alone);
* :class:`AskM1First` — none, m1 or both: m2 is never asked alone.
"""

from __future__ import annotations

from typing import ClassVar, Self

import numpy as np

from biteask.calibration import CalibrationData, ModuleCalibration
from biteask.outputs import BoolArray, FloatArray
from biteask.rules.base import NotFittedError, Rule, RuleTags, TimestepFeatures, Verdicts
from biteask.spec import M1, M2, Module, module_named
from biteask.workload import DEFAULT_INCREMENTS

#: (ask m1, ask m2), fewer questions first (argmin keeps the first of a tie).
ALL_OPTIONS: tuple[tuple[bool, bool], ...] = (
    (False, False),
    (True, False),
    (False, True),
    (True, True),
)


def expected_cost(
    w: FloatArray,
    p1: FloatArray,
    p2: FloatArray,
    p2_told: FloatArray,
    costs: tuple[float, float],
    option: tuple[bool, bool],
) -> FloatArray:
    """J of one option per lane (p: the chance that a silent module is right).

    w = 0.35, m1 right with 0.6, m2 with 0.9 (0.95 on the true label): asking
    m1 alone costs 0.35·0.15 + 0.65·(1 − 1·0.95) = 0.0525 + 0.0325 = 0.085.

    >>> w, p1, p2, p2_told = (np.array([v]) for v in (0.35, 0.6, 0.9, 0.95))
    >>> float(expected_cost(w, p1, p2, p2_told, (0.15, 0.1), (True, False))[0])
    0.085
    """
    ask1, ask2 = option
    right1 = np.ones_like(p1) if ask1 else p1
    right2 = np.ones_like(p2) if ask2 else (p2_told if ask1 else p2)
    asked = costs[0] * ask1 + costs[1] * ask2
    result: FloatArray = np.round(w * asked + (1.0 - w) * (1.0 - right1 * right2), 12)
    return result


class WhichModule(Rule):
    """Ask the module (or both, or none) that minimises J for the bite; see the module docstring."""

    name = "which_module"
    title = "WHICH MODULE"
    colour = "tab:purple"
    marker = "P"
    #: The engine plans both modules' questions at m1's turn (end to end).
    tags = RuleTags(plans_bite=True, fits_bite=True)
    options: ClassVar[tuple[tuple[bool, bool], ...]] = ALL_OPTIONS
    module_: Module

    def __init__(
        self,
        label_cost: float = DEFAULT_INCREMENTS["label"],
        action_cost: float = DEFAULT_INCREMENTS["action"],
    ) -> None:
        self.label_cost, self.action_cost = float(label_cost), float(action_cost)

    @property
    def costs(self) -> tuple[float, float]:
        """(m1's question's cost, m2's)."""
        return (self.label_cost, self.action_cost)

    def fit(self, calibration: ModuleCalibration) -> Self:
        """Refused: the rule must know its module (:meth:`fit_bite`)."""
        raise ValueError(f"{self.name} is fitted per module: call fit_bite(data, module)")

    def fit_bite(self, calibration: CalibrationData, module: Module | str) -> Self:
        """Which module this instance decides for (it learns nothing from calibration).

        The objective is that of the paper's bite (m1, then m2): another module
        is refused, never priced as one of them.
        """
        spec = module_named(module)  # a name: m1 or m2; a spec: any, refused below
        if spec is not M1 and spec is not M2:
            raise ValueError(f"{self.name} decides for the paper's m1 and m2 only, not {spec.name}")
        self.module_ = spec
        return self

    @property
    def cost(self) -> float:
        """The cost of this instance's own module's question."""
        try:
            module = self.module_
        except AttributeError:
            raise NotFittedError(f"{self.name} does not know its module: call fit_bite") from None
        return self.costs[(M1, M2).index(module)]

    def decide_many(self, features: TimestepFeatures, workload: FloatArray) -> Verdicts:
        """One module alone: ask iff w · cost < (1 − w) · (1 − c*/100)."""
        p = features.c_star / 100.0
        ask_cost = np.round(workload * self.cost, 12)
        act_cost = np.round((1.0 - workload) * (1.0 - p), 12)
        quantities = {"c_star": features.c_star, "J_ask": ask_cost, "J_act": act_cost}
        return Verdicts(ask_cost < act_cost, {**quantities, **self.common(workload)})

    def plan(
        self,
        m1: TimestepFeatures,
        m2: TimestepFeatures,
        m2_told: TimestepFeatures,
        workload: FloatArray,
    ) -> tuple[BoolArray, BoolArray, dict[str, FloatArray]]:
        """Both modules' questions for one timestep: (ask m1, ask m2, quantities for m1's log)."""
        p1, p2, p2_told = (f.c_star / 100.0 for f in (m1, m2, m2_told))
        costs = np.stack(
            [expected_cost(workload, p1, p2, p2_told, self.costs, o) for o in self.options]
        )
        best = np.argmin(costs, axis=0)
        chosen = np.array(self.options)[best]
        quantities = {
            "c_star": m1.c_star,
            "J": costs[best, np.arange(best.size)],
            "option": best.astype(np.float64),
            **self.common(workload),
        }
        return chosen[:, 0], chosen[:, 1], quantities


class AskBoth(WhichModule):
    """The same objective, but a bite asks either no question or both."""

    name = "which_module_both"
    title = "J: BOTH"
    colour = "tab:pink"
    marker = "h"
    options = ((False, False), (True, True))


class AskM1First(WhichModule):
    """The same objective, but m2 is never asked alone (m1, the upstream module, first)."""

    name = "which_module_m1_first"
    title = "J: M1 FIRST"
    colour = "tab:olive"
    marker = "d"
    options = ((False, False), (True, False), (True, True))
