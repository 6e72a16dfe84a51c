"""expected_cost's knob grid spans its frontier: from asking every time to never asking.

Worked by hand. A calibration set of 38 right answers at one c* leaves the
slope nothing to learn, so p = (0 + 1) / (38 + 2) = 0.025 at any c* (the
Laplace prior of ``tests/test_retry_rules.py``), and at a retry
p = 1 − (1 − 0.025)(1 − 0.8) = 0.805. A question is asked iff
p > cost_ratio · (1 + w), w ∈ [0, 1]:

* at the grid's smallest cost ratio, 0.01: 0.025 > 0.01 · 2 = 0.02 even worn
  out, so every first attempt asks (the old grid's 0.05 never did:
  0.025 < 0.05 — its frontier stopped short of SR 1 on m1);
* at its largest, 1.0: 0.805 < 1 · (1 + 0), so not even a retry asks, fresh
  (the old grid's 0.7 still asked there: 0.805 > 0.7).
"""

from __future__ import annotations

import numpy as np
import pytest

from biteask.calibration import ModuleCalibration
from biteask.outputs import Candidate, ModuleOutput, OutputArrays, Vocabulary
from biteask.protocol.run import ProtocolConfig
from biteask.rules import ExpectedCost, ItemHistory, check_rule
from biteask.rules.expected_cost import COST_RATIO_GRID
from biteask.study import StudySpec, run_seeds


def _all_right(n: int) -> ModuleCalibration:
    vocab = Vocabulary()
    arrays = OutputArrays.from_outputs(
        [ModuleOutput((Candidate("banana", 90.0),)) for _ in range(n)], vocab
    )
    ids = [f"i{k}" for k in range(n)]
    return ModuleCalibration.from_arrays(ids, arrays, ["banana"] * n, np.ones(n, dtype=bool))


def test_the_grid_runs_from_asking_every_first_attempt_to_asking_nothing() -> None:
    out = [ModuleOutput((Candidate("banana", 90.0),))]
    low, high = min(COST_RATIO_GRID), max(COST_RATIO_GRID)
    asks_all = ExpectedCost(cost_ratio=low).fit(_all_right(38))
    first = asks_all.decide(out, 1.0)
    assert first.quantities["p_wrong"] == pytest.approx(0.025, abs=1e-4)
    assert first.queried is True
    silent = ExpectedCost(cost_ratio=high).fit(_all_right(38))
    retry = silent.decide(out, 0.0, ItemHistory(2, 1))
    assert retry.quantities["p_wrong"] == pytest.approx(0.805, abs=1e-4)
    assert retry.queried is False


def test_the_grid_is_sorted_and_every_value_builds_the_rule() -> None:
    assert list(COST_RATIO_GRID) == sorted(set(COST_RATIO_GRID))
    assert "one_equals_many" in check_rule("expected_cost", module="m2")


def test_on_the_simulator_the_m1_frontier_reaches_sr_1_and_no_question() -> None:
    # One seed of the default study: the frontier holds the knob at every grid value.
    spec = StudySpec(config=ProtocolConfig(rules=("expected_cost",), end_to_end=False))
    (metrics,) = run_seeds(spec, (0,))
    points = metrics.frontier[("m1", "expected_cost")]
    assert [value for value, _, _ in points] == list(COST_RATIO_GRID)
    assert max(sr for _, _, sr in points) == 1.0
    assert min(q for _, q, _ in points) == 0


def test_the_fitted_model_is_reused_only_for_the_same_calibration() -> None:
    # A study fits the rule once per knob value: the model does not depend on the
    # cost ratio, so the same calibration gives the same model, another one its own.
    same = [ExpectedCost(cost_ratio=r).fit(_all_right(38)).model_ for r in COST_RATIO_GRID]
    assert all(model == same[0] for model in same)
    other = ExpectedCost().fit(_all_right(8)).model_
    # (0 + 1) / (8 + 2) = 0.1: the intercept is logit(0.1) = −2.197, not logit(0.025).
    assert other[0] == pytest.approx(np.log(0.1 / 0.9), abs=0.01)
    assert same[0][0] == pytest.approx(np.log(0.025 / 0.975), abs=0.01)
