"""expected_cost_batch: the batch's mean confidence and its agreement, each taken at its word.

Worked by hand with the model at the prior's centre (a = 0, b = 1: p = 1 − c/100
before the batch): logit p₁ = log((100 − c̄*)/c̄*) + log((1 − s*)/s*).

* c̄* = 80, s* = 0.7: log(0.25) + log(3/7) = −1.386294 − 0.847298 = −2.233592,
  p₁ = 0.096774 (that is, odds 0.25 · 3/7 = 3/28, p = 3/31).
* c̄* = 50, s* = 0.3 (a majority of three trials in ten): log(1) + log(7/3), p₁ = 0.7.
* A retry repeating a failed answer: p = 1 − (1 − p₁)(1 − 0.8) = 1 − (28/31) · 0.2 = 0.819355.
"""

from __future__ import annotations

import numpy as np
import pytest

from biteask.outputs import Candidate, ModuleOutput
from biteask.rules import ItemHistory, check_rule
from biteask.rules.expected_cost_batch import ExpectedCostBatch
from biteask.rules.registry import resolve_rule


def _rule(cost_ratio: float = 0.2) -> ExpectedCostBatch:
    rule = ExpectedCostBatch(cost_ratio=cost_ratio)
    rule.model_ = (0.0, 1.0)
    return rule


def _batch(top: str, confidence: float, agreeing: int, n: int = 10) -> list[ModuleOutput]:
    same = [ModuleOutput((Candidate(top, confidence),))] * agreeing
    others = [ModuleOutput((Candidate(f"other{k}", confidence),)) for k in range(n - agreeing)]
    return same + others


def test_the_stated_odds_of_the_confidence_and_the_agreement_multiply() -> None:
    verdict = _rule().decide(_batch("tofu", 80.0, 7), 0.0)
    assert verdict.quantities["p_wrong"] == pytest.approx(3 / 31)
    assert verdict.queried is False  # 0.0968 < 0.2
    split = _rule().decide(_batch("tofu", 50.0, 3), 0.0)
    assert split.quantities["p_wrong"] == pytest.approx(0.7)
    assert split.queried is True


def test_a_repeated_failed_answer_persists_as_in_expected_cost() -> None:
    repeat = ItemHistory(attempt=2, failures=1, repeats_failure=True)
    verdict = _rule(0.5).decide(_batch("tofu", 80.0, 7), 0.0, repeat)
    assert verdict.quantities["p_wrong"] == pytest.approx(1 - (28 / 31) * 0.2)
    assert verdict.queried is True
    fresh = ItemHistory(attempt=2, failures=1, repeats_failure=False)
    assert _rule(0.5).decide(_batch("tofu", 80.0, 7), 0.0, fresh).queried is False


def test_it_is_a_batch_rule_registered_with_its_knob_and_it_passes_check_rule() -> None:
    cls = resolve_rule("expected_cost_batch")
    assert cls is ExpectedCostBatch
    assert cls.tags.uses_batch and cls.tags.knob == "cost_ratio"
    # One batch decided alone equals the same batch among many (check_rule's battery).
    for module in ("m1", "m2"):
        assert "one_equals_many" in check_rule("expected_cost_batch", module=module)
    # The agreement is clipped: a unanimous batch is one in ten from certain, not certain.
    unanimous = _rule().decide(_batch("tofu", 90.0, 10), 0.0)
    assert unanimous.quantities["p_wrong"] == pytest.approx(1 / (1 + 9 * 19))
    assert np.isfinite(unanimous.quantities["p_wrong"])
