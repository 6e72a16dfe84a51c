"""expected_cost_bite: both questions planned at m1's turn, a retry's failure blamed by Bayes.

Worked by hand. m1's calibration: 38 right answers at c* 90, so p₁ = 1/40 =
0.025 at any c*; m2's: 8 right and 2 wrong at c* 90, so p₂ = (2 + 1)/(10 + 2)
= 0.25 (the Laplace prior of expected_cost; the slope has nothing to learn).
J(S) = cost_ratio · (1 + w) · |S| + 1 − ∏_{i ∉ S} (1 − rᵢ).

* First attempt, cost 0.2, w = 0: J(∅) = 1 − 0.975 · 0.75 = 0.26875,
  J(m1) = 0.2 + 0.25 = 0.45, J(m2) = 0.2 + 0.025 = 0.225, J(both) = 0.4:
  asks m2. At w = 1 a question costs 0.4: J(m2) = 0.425 > J(∅): no question.
* First retry, cost 0.3, w = 0: the bite failed with 0.26875; blame m1
  0.025/0.26875 = 0.0930, m2 0.9302; r₁ = 0.8 · 0.0930 + 0.2 · 0.025 =
  0.0794, r₂ = 0.8 · 0.9302 + 0.2 · 0.25 = 0.7942. J(∅) = 1 − 0.9206 · 0.2058
  = 0.8105, J(m1) = 0.3 + 0.7942 = 1.0942, J(m2) = 0.3 + 0.0794 = 0.3794,
  J(both) = 0.6: asks m2 alone (expected_cost, per module, asks both: 0.805
  and 0.85 > 0.3).
* A retry after m2 asked about the item (m1 did not): m2 was right then, so
  m1 is to blame: r₁ = 0.8 + 0.2 · 0.025 = 0.805, r₂ = 0.25. J(m1) = 0.3 +
  0.25 = 0.55, J(both) = 0.6, J(m2) = 0.3 + 0.805 = 1.105: asks m1 alone.
"""

from __future__ import annotations

import numpy as np
import pytest

from biteask.calibration import CalibrationData, ModuleCalibration
from biteask.errors import BiteaskInputError
from biteask.outputs import Candidate, ModuleOutput, OutputArrays, Vocabulary
from biteask.protocol.run import ProtocolConfig
from biteask.rules import (
    ExpectedCostBite,
    ItemHistory,
    NotFittedError,
    TimestepFeatures,
    check_rule,
)
from biteask.study import StudySpec, run_seeds


def _calibration(right: list[bool]) -> ModuleCalibration:
    vocab = Vocabulary()
    outputs = [ModuleOutput((Candidate("banana", 90.0),)) for _ in right]
    arrays = OutputArrays.from_outputs(outputs, vocab)
    ids = [f"i{k}" for k in range(len(right))]
    return ModuleCalibration.from_arrays(ids, arrays, ["banana"] * len(ids), np.array(right))


def _fitted(cost_ratio: float) -> ExpectedCostBite:
    data = CalibrationData(_calibration([True] * 38), _calibration([True] * 8 + [False] * 2))
    return ExpectedCostBite(cost_ratio=cost_ratio).fit_bite(data, "m1")


def _features(history: ItemHistory) -> TimestepFeatures:
    zeros, ids = np.zeros(1), np.zeros(1, dtype=np.int64)
    plain = TimestepFeatures(np.full(1, 90.0), zeros, zeros, zeros, zeros, zeros, ids, ids)
    return plain.with_history(history.arrays())


def _plan(rule: ExpectedCostBite, w: float, h1: ItemHistory, h2: ItemHistory) -> tuple[bool, bool]:
    m1, m2 = _features(h1), _features(h2)
    ask1, ask2, quantities = rule.plan(m1, m2, m2, np.full(1, w))
    assert set(quantities) >= {"p_wrong", "p_wrong_m2", "J", "option"}
    return bool(ask1[0]), bool(ask2[0])


def test_a_first_attempt_asks_the_riskier_module_while_a_question_is_cheap() -> None:
    first = ItemHistory()
    assert _plan(_fitted(0.2), 0.0, first, first) == (False, True)
    assert _plan(_fitted(0.2), 1.0, first, first) == (False, False)


def test_a_retry_asks_the_module_to_blame_not_both() -> None:
    rule = _fitted(0.3)
    retry = ItemHistory(attempt=2, failures=1)
    m1, m2 = _features(retry), _features(retry)
    r1, r2, _ = rule.risks(m1, m2, m2)
    # lbfgs stops near the optimum (p1 = 0.02508, not 0.025): hence 1e-3.
    assert float(r1[0]) == pytest.approx(0.0794, abs=1e-3)
    assert float(r2[0]) == pytest.approx(0.7942, abs=1e-3)
    assert _plan(rule, 0.0, retry, retry) == (False, True)
    m2_asked = ItemHistory(attempt=3, failures=2, asked=True)
    third = ItemHistory(attempt=3, failures=2)
    assert _plan(rule, 0.0, third, m2_asked) == (True, False)


def test_alone_on_one_module_it_is_expected_cost_and_it_passes_check_rule() -> None:
    rule = _fitted(0.2)
    out = [ModuleOutput((Candidate("banana", 90.0),))]
    # m1's own model: p = 0.025 < 0.2, no question; at a retry 0.805 > 0.2.
    assert rule.decide(out, 0.0).queried is False
    assert rule.decide(out, 0.0, ItemHistory(2, 1)).queried is True
    with pytest.raises(NotFittedError):
        ExpectedCostBite().risks(*(_features(ItemHistory()),) * 3)
    with pytest.raises(BiteaskInputError, match="workload_weight"):
        ExpectedCostBite(workload_weight=-1.0)
    for module in ("m1", "m2"):
        assert "one_equals_many" in check_rule("expected_cost_bite", module=module)


def test_it_runs_end_to_end_in_a_study_seed_with_its_frontier() -> None:
    spec = StudySpec(config=ProtocolConfig(rules=("expected_cost_bite",)))
    (metrics,) = run_seeds(spec, (0,))
    points = metrics.frontier[("end_to_end", "expected_cost_bite")]
    # From every question (16 items, both modules) to none.
    assert points[0][1] == 32 and points[0][2] == 1.0
    assert points[-1][1] == 0
