"""expected_cost's knob grid spans its frontier: from asking nearly every time to never.

Worked by hand. A calibration set of n right answers at one c* (x₀ = log((100
− c*)/c*), the stated log-odds of "wrong") pins only the logit z = a + b·x₀
there. The MAP under the prior a ~ N(0, 1), b ~ N(1, 1) is stationary where
n·σ(z) + a = 0 and n·σ(z)·x₀ + (b − 1) = 0, so a = −n·σ(z), b = 1 + x₀·a and
z solves z = x₀ − n·σ(z)·(1 + x₀²): one equation, solved here with brentq
(the rule uses L-BFGS on both parameters). For 38 right answers at c* 90:
x₀ = −2.1972, z = −4.5388, p = 0.01057, a = −0.4018, b = 1.8828. A question is
asked iff p > cost_ratio · (1 + w), w ∈ [0, 1]:

* at the grid's smallest cost ratio, 0.01: an answer at c* 60 (x = −0.405,
  p = σ(a + b·x) = 0.238) asks even worn out (> 0.02); one at c* 90 asks when
  the person is fresh (0.0106 > 0.01) but not worn out (< 0.02);
* at its largest, 1.0: a retry repeating a failed answer has p = 1 − (1 −
  0.0106)(1 − 0.8) = 0.8021 < 1 · (1 + 0), so not even a retry asks, fresh.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy import optimize, special

from biteask.calibration import ModuleCalibration
from biteask.outputs import Candidate, ModuleOutput, OutputArrays, Vocabulary
from biteask.protocol.run import ProtocolConfig
from biteask.rules import ExpectedCost, ItemHistory, check_rule
from biteask.rules.expected_cost import COST_RATIO_GRID
from biteask.spec import Scope
from biteask.study import StudySpec, run_seeds


def _all_right(n: int) -> ModuleCalibration:
    vocab = Vocabulary()
    arrays = OutputArrays.from_outputs(
        [ModuleOutput((Candidate("banana", 90.0),)) for _ in range(n)], vocab
    )
    ids = [f"i{k}" for k in range(n)]
    return ModuleCalibration.from_arrays(ids, arrays, ["banana"] * n, np.ones(n, dtype=bool))


def _map_at_one_c(n: int, c: float) -> tuple[float, float]:
    """(a, b) of the MAP for n right answers all at c* = c (module doc)."""
    x0 = math.log((100.0 - c) / c)
    z = optimize.brentq(lambda z: z - x0 + n * special.expit(z) * (1 + x0 * x0), -50.0, 50.0)
    a = -n * float(special.expit(z))
    return a, 1.0 + x0 * a


def test_the_fit_is_the_map_worked_by_hand() -> None:
    a, b = _map_at_one_c(38, 90.0)
    assert (round(a, 4), round(b, 4)) == (-0.4018, 1.8828)
    model = ExpectedCost().fit(_all_right(38)).model_
    assert model == pytest.approx((a, b), abs=1e-4)


def test_the_grid_runs_from_asking_nearly_every_first_attempt_to_asking_nothing() -> None:
    a, b = _map_at_one_c(38, 90.0)
    p90 = float(special.expit(a + b * math.log(10 / 90)))
    p60 = float(special.expit(a + b * math.log(40 / 60)))
    assert (round(p90, 5), round(p60, 3)) == (0.01057, 0.238)
    low, high = min(COST_RATIO_GRID), max(COST_RATIO_GRID)
    asks_all = ExpectedCost(cost_ratio=low).fit(_all_right(38))
    unsure = [ModuleOutput((Candidate("banana", 60.0),))]
    sure = [ModuleOutput((Candidate("banana", 90.0),))]
    worn_out = asks_all.decide(unsure, 1.0)
    assert worn_out.quantities["p_wrong"] == pytest.approx(p60, abs=1e-4)
    assert worn_out.queried is True
    assert asks_all.decide(sure, 0.0).queried is True
    assert asks_all.decide(sure, 1.0).queried is False
    silent = ExpectedCost(cost_ratio=high).fit(_all_right(38))
    retry = silent.decide(sure, 0.0, ItemHistory(2, 1, repeats_failure=True))
    assert retry.quantities["p_wrong"] == pytest.approx(1 - (1 - p90) * 0.2, abs=1e-4)
    assert retry.queried is False


def test_the_grid_is_sorted_and_every_value_builds_the_rule() -> None:
    assert list(COST_RATIO_GRID) == sorted(set(COST_RATIO_GRID))
    assert "one_equals_many" in check_rule("expected_cost", module="m2")


def test_on_the_simulator_the_m1_frontier_reaches_sr_1_and_no_question() -> None:
    # One seed of the default study: the frontier holds the knob at every grid value.
    spec = StudySpec(config=ProtocolConfig(rules=("expected_cost",), end_to_end=False))
    (metrics,) = run_seeds(spec, (0,))
    points = metrics.frontier[(Scope.of("m1"), "expected_cost")]
    assert [value for value, _, _ in points] == list(COST_RATIO_GRID)
    assert max(sr for _, _, sr in points) == 1.0
    assert min(q for _, q, _ in points) == 0


def test_the_fitted_model_is_reused_only_for_the_same_calibration() -> None:
    # A study fits the rule once per knob value: the model does not depend on the
    # cost ratio, so the same calibration gives the same model, another one its own.
    same = [ExpectedCost(cost_ratio=r).fit(_all_right(38)).model_ for r in COST_RATIO_GRID]
    assert all(model == same[0] for model in same)
    other = ExpectedCost().fit(_all_right(8)).model_
    assert other == pytest.approx(_map_at_one_c(8, 90.0), abs=1e-4)
    assert same[0] == pytest.approx(_map_at_one_c(38, 90.0), abs=1e-4)
