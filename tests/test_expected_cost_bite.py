"""expected_cost_bite: each module decided in turn for the bite, a retry's failure blamed by Bayes.

Worked by hand, with the models set so that p₁ = 0.025 and p₂ = 0.25 at any
c* (slope 0), and p₂′ = 0.25 (m2's risk before it answers, and once told the
true label); persistence 0.8. J(S) = cost_ratio · (1 + w) · |S| + P(the bite
fails | S).

* m1's turn, first attempt, cost 0.2, w = 0: J(∅) = 1 − 0.975 · 0.75 =
  0.26875, J(m1) = 0.2 + p₂′ = 0.45, J(m2) = 0.2 + 0.025 = 0.225, J(both) =
  0.4: the plan is m2 alone, so m1 acts (option 2).
* m1's turn, first retry, m1's answer repeating the failed bite's (so m2,
  told the same label, is taken to repeat too), cost 0.3, w = 0: the bite
  failed with 0.26875; blame m1 b₁ = 0.025/0.26875 = 0.0930; r₁ = 0.8 · 0.0930
  + 0.2 · 0.025 = 0.0794. J(∅) = 0.8 + 0.2 · 0.26875 = 0.85375, J(m1) = 0.3 +
  0.9070 · (0.8 + 0.2 · 0.25) + 0.0930 · 0.25 = 1.0942, J(m2) = 0.3 + r₁ =
  0.3794, J(both) = 0.6: m1 acts (expected_cost, per module, asks both:
  0.805 and 0.85 > 0.3).
* The same retry with a new m1 answer: a new try, r₁ = 0.025, r₂ = p₂′ =
  0.25, J(∅) = 0.26875 < J(m2) = 0.325: no question.
* A retry after m2 asked about the item (m1 did not): m2 was right then, so
  m1 is to blame: r₁ = 0.8 + 0.2 · 0.025 = 0.805, r₂ = 0.25. J(∅) = 1 − 0.195
  · 0.75 = 0.85375, J(m1) = 0.3 + 0.25 = 0.55, J(both) = 0.6, J(m2) = 0.3 +
  0.805 = 1.105: m1 asks.
* m2's turn, m1 decided: where m1 asked, m2 asks iff r₂ > the question's
  cost (0.25 > 0.2 yes, > 0.3 no); where m1 acted at the repeated retry and
  m2 repeats too, asking m2 saves J(∅) − r₁ = 0.85375 − 0.0794 = 0.7743 > 0.3.
  At that retry with m2's *new* answer (r₂ = p₂ = 0.25) it saves 1 − (1 −
  0.0794)(1 − 0.25) − 0.0794 = 0.2302 < 0.3: m2 acts. Where m1 asked at the
  retry and m2 still repeats, the label m2 failed with was the person's: the
  failure was m2's, r₂ = 0.8 + 0.2 · 0.25 = 0.85.
"""

from __future__ import annotations

import math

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
from biteask.spec import END_TO_END
from biteask.study import StudySpec, run_seeds


def _calibration(right: list[bool]) -> ModuleCalibration:
    vocab = Vocabulary()
    outputs = [ModuleOutput((Candidate("banana", 90.0),)) for _ in right]
    arrays = OutputArrays.from_outputs(outputs, vocab)
    ids = [f"i{k}" for k in range(len(right))]
    return ModuleCalibration.from_arrays(ids, arrays, ["banana"] * len(ids), np.array(right))


def _logit(p: float) -> float:
    return math.log(p / (1.0 - p))


def _fitted(cost_ratio: float) -> ExpectedCostBite:
    """Fitted, then its models set to p₁ = 0.025, p₂ = p₂′ = 0.25 at any c* (module doc)."""
    data = CalibrationData(_calibration([True] * 38), _calibration([True] * 8 + [False] * 2))
    rule = ExpectedCostBite(cost_ratio=cost_ratio).fit_bite(data, "m1")
    rule.models_ = ((_logit(0.025), 0.0), (_logit(0.25), 0.0))
    rule.model_ = rule.models_[0]
    rule.m2_told_risk_ = 0.25
    return rule


def _features(history: ItemHistory) -> TimestepFeatures:
    zeros, ids = np.zeros(1), np.zeros(1, dtype=np.int64)
    plain = TimestepFeatures(np.full(1, 90.0), zeros, zeros, zeros, zeros, zeros, ids, ids)
    return plain.with_history(history.arrays())


def _first(rule: ExpectedCostBite, w: float, h1: ItemHistory, m2_asked: bool = False) -> bool:
    verdicts = rule.first(_features(h1), np.full(1, w), np.array([m2_asked]))
    assert set(verdicts.quantities) >= {"p_wrong", "p_wrong_m2", "J", "option"}
    return bool(verdicts.queried[0])


REPEAT = ItemHistory(attempt=2, failures=1, repeats_failure=True)
NEW = ItemHistory(attempt=2, failures=1, repeats_failure=False)


def test_a_first_attempt_plans_the_riskier_module_while_a_question_is_cheap() -> None:
    verdicts = _fitted(0.2).first(_features(ItemHistory()), np.zeros(1))
    assert float(verdicts.quantities["J"][0]) == pytest.approx(0.225)
    assert float(verdicts.quantities["option"][0]) == 2.0  # (m1 acts, m2 asks)
    assert verdicts.queried.tolist() == [False]


def test_a_repeated_retry_blames_m2_and_m1_acts() -> None:
    rule = _fitted(0.3)
    risks = rule.unheard(_features(REPEAT))
    b1 = 0.025 / 0.26875
    assert float(risks.b1[0]) == pytest.approx(b1)
    assert float(risks.r1[0]) == pytest.approx(0.8 * b1 + 0.2 * 0.025)
    assert bool(risks.both_repeat[0])
    assert float(rule.fails_acting(risks)[0]) == pytest.approx(0.85375)
    assert float(rule.fails_asking_m1(risks)[0]) == pytest.approx((1 - b1) * 0.85 + b1 * 0.25)
    verdicts = rule.first(_features(REPEAT), np.zeros(1))
    assert float(verdicts.quantities["J"][0]) == pytest.approx(0.3 + 0.8 * b1 + 0.005)
    assert verdicts.queried.tolist() == [False]


def test_a_new_answer_after_a_failure_is_a_new_try() -> None:
    rule = _fitted(0.3)
    risks = rule.unheard(_features(NEW))
    assert float(risks.r1[0]) == pytest.approx(0.025)
    assert float(risks.r2[0]) == pytest.approx(0.25)
    verdicts = rule.first(_features(NEW), np.zeros(1))
    assert float(verdicts.quantities["option"][0]) == 0.0
    assert float(verdicts.quantities["J"][0]) == pytest.approx(0.26875)


def test_after_m2_asked_m1_is_to_blame() -> None:
    rule = _fitted(0.3)
    third = ItemHistory(attempt=3, failures=2, repeats_failure=True)
    risks = rule.unheard(_features(third), np.array([True]))
    assert float(risks.r1[0]) == pytest.approx(0.805)
    assert float(risks.r2[0]) == pytest.approx(0.25)
    assert _first(rule, 0.0, third, m2_asked=True) is True
    # Not told that m2 asked, the same retry blames m2 (b₁ = 0.0930) and m1 acts.
    assert _first(rule, 0.0, third) is False


def test_m2_decides_again_at_its_own_turn() -> None:
    first = _features(ItemHistory())
    yes, no = np.array([True]), np.array([False])
    for cost, expected in ((0.2, True), (0.3, False)):
        verdicts = _fitted(cost).second(first, yes, first, np.zeros(1))
        assert verdicts.queried.tolist() == [expected]
        assert float(verdicts.quantities["gain"][0]) == pytest.approx(0.25)
    r1 = 0.8 * 0.025 / 0.26875 + 0.005
    repeated = _fitted(0.3).second(_features(REPEAT), no, _features(REPEAT), np.zeros(1))
    assert repeated.queried.tolist() == [True]
    assert float(repeated.quantities["gain"][0]) == pytest.approx(0.85375 - r1)
    # m1 asked at the retry and m2 repeats its failed answer: told the person's label,
    # the one it failed with, so the failure was m2's: r₂ = 0.8 + 0.2 · 0.25 = 0.85.
    confirmed = _fitted(0.3).second(_features(REPEAT), yes, _features(REPEAT), np.zeros(1))
    assert float(confirmed.quantities["gain"][0]) == pytest.approx(0.85)
    new_m2 = _fitted(0.3).second(_features(REPEAT), no, _features(NEW), np.zeros(1))
    assert float(new_m2.quantities["gain"][0]) == pytest.approx(1 - (1 - r1) * 0.75 - r1)
    assert new_m2.queried.tolist() == [False]


def test_alone_on_one_module_it_is_expected_cost_and_it_passes_check_rule() -> None:
    rule = _fitted(0.2)
    out = [ModuleOutput((Candidate("banana", 90.0),))]
    # m1's own model: p = 0.025 < 0.2, no question; at a repeated retry 0.805 > 0.2,
    # and at a retry whose answers are not known (None) too; a new answer is a new try.
    assert rule.decide(out, 0.0).queried is False
    assert rule.decide(out, 0.0, REPEAT).queried is True
    assert rule.decide(out, 0.0, ItemHistory(2, 1)).queried is True
    assert rule.decide(out, 0.0, NEW).queried is False
    with pytest.raises(NotFittedError):
        ExpectedCostBite().first(_features(ItemHistory()), np.zeros(1))
    with pytest.raises(BiteaskInputError, match="workload_weight"):
        ExpectedCostBite(workload_weight=-1.0)
    for module in ("m1", "m2"):
        assert "one_equals_many" in check_rule("expected_cost_bite", module=module)


def test_it_runs_end_to_end_in_a_study_seed_with_its_frontier() -> None:
    spec = StudySpec(config=ProtocolConfig(rules=("expected_cost_bite",)))
    (metrics,) = run_seeds(spec, (0,))
    points = metrics.frontier[(END_TO_END, "expected_cost_bite")]
    # From nearly every question (16 items, both modules: 32; the surest answers act)
    # to none; asking more never loses success.
    assert 28 <= points[0][1] <= 32 and points[0][2] >= 0.95
    assert points[-1][1] == 0
    assert points[0][2] > points[-1][2]
