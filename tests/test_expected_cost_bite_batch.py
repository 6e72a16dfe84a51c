"""expected_cost_bite_batch: expected_cost_bite's bite, each first-attempt risk read from the batch.

Worked by hand, both models at the prior's centre (a = 0, b = 1: p = 1 − c/100
before the batch), p₂′ = 0.25, no robot calibration (s = 1):

* m1's batch c̄* = 80, s* = 0.7: odds 0.25 · 3/7 = 3/28, p₁ = 3/31 = 0.096774
  (one trial's c* = 80 would read 0.2). At m1's turn, cost 0.2, w = 0:
  J(∅) = 1 − (28/31) · 0.75 = 10/31 = 0.322581, J(m1) = 0.2 + 0.25 = 0.45,
  J(m2) = 0.2 + 3/31 = 0.296774, J(both) = 0.4: the plan is m2 alone
  (option 2), m1 acts. ``expected_cost_bite`` on c* = 80 (p₁ = 0.2) at cost
  0.25: J(∅) = 0.4, J(m1) = 0.5, J(m2) = 0.45, J(both) = 0.5: no question.
* m2's turn where m1 asked: m2's batch c̄* = 50, s* = 0.3 (a majority of three
  in ten): odds 1 · 7/3, p₂ = 0.7 > 0.5, m2 asks; its first trial's c* = 90
  reads 0.1 to ``expected_cost_bite``, which does not ask.
"""

from __future__ import annotations

import numpy as np
import pytest

from biteask.calibration import CalibrationData, ModuleCalibration
from biteask.outputs import Candidate, ModuleOutput, OutputArrays, Vocabulary
from biteask.protocol.run import ProtocolConfig
from biteask.rules import ExpectedCostBite, ItemHistory, TimestepFeatures, check_rule
from biteask.rules.expected_cost_bite_batch import ExpectedCostBiteBatch
from biteask.rules.registry import BEYOND_PAPER_RULES, resolve_rule
from biteask.spec import END_TO_END
from biteask.study import StudySpec, run_seeds


def _calibration(right: list[bool]) -> ModuleCalibration:
    outputs = [ModuleOutput((Candidate("banana", 90.0),)) for _ in right]
    arrays = OutputArrays.from_outputs(outputs, Vocabulary())
    ids = [f"i{k}" for k in range(len(right))]
    return ModuleCalibration.from_arrays(ids, arrays, ["banana"] * len(ids), np.array(right))


def _fitted(cls: type[ExpectedCostBite], cost_ratio: float) -> ExpectedCostBite:
    """Fitted, then both models set to the prior's centre and p₂′ to 0.25 (module doc)."""
    data = CalibrationData(_calibration([True] * 8), _calibration([True] * 8))
    rule = cls(cost_ratio=cost_ratio).fit_bite(data, "m1")
    rule.models_ = ((0.0, 1.0), (0.0, 1.0))
    rule.model_ = rule.models_[0]
    rule.m2_told_risk_ = 0.25
    return rule


def _features(c_star: float, c_bar: float, s_top: float) -> TimestepFeatures:
    zeros, ids = np.zeros(1), np.zeros(1, dtype=np.int64)
    plain = TimestepFeatures(
        np.full(1, c_star), np.full(1, c_bar), np.full(1, s_top), zeros, zeros, zeros, ids, ids
    )
    return plain.with_history(ItemHistory().arrays())


def test_m1s_turn_reads_the_batch_and_plans_m2_alone() -> None:
    feats = _features(80.0, 80.0, 0.7)
    verdicts = _fitted(ExpectedCostBiteBatch, 0.2).first(feats, np.zeros(1))
    assert float(verdicts.quantities["p_wrong"][0]) == pytest.approx(3 / 31)
    assert float(verdicts.quantities["J"][0]) == pytest.approx(0.2 + 3 / 31)
    assert float(verdicts.quantities["option"][0]) == 2.0  # (m1 acts, m2 asks)
    assert verdicts.queried.tolist() == [False]
    # One trial's c* = 80 reads 0.2 to expected_cost_bite; at cost 0.25 acting is cheapest.
    single = _fitted(ExpectedCostBite, 0.25).first(feats, np.zeros(1))
    assert float(single.quantities["p_wrong"][0]) == pytest.approx(0.2)
    assert float(single.quantities["J"][0]) == pytest.approx(0.4)
    assert float(single.quantities["option"][0]) == 0.0


def test_m2s_turn_reads_its_own_batch() -> None:
    m1, m2 = _features(80.0, 80.0, 0.7), _features(90.0, 50.0, 0.3)
    yes = np.array([True])
    batch = _fitted(ExpectedCostBiteBatch, 0.5).second(m1, yes, m2, np.zeros(1))
    assert float(batch.quantities["gain"][0]) == pytest.approx(0.7)
    assert batch.queried.tolist() == [True]
    single = _fitted(ExpectedCostBite, 0.5).second(m1, yes, m2, np.zeros(1))
    assert float(single.quantities["gain"][0]) == pytest.approx(0.1)
    assert single.queried.tolist() == [False]


def test_alone_it_is_expected_cost_batch_registered_and_it_passes_check_rule() -> None:
    rule = _fitted(ExpectedCostBiteBatch, 0.05)
    split = [ModuleOutput((Candidate("tofu", 90.0),))] * 6 + [
        ModuleOutput((Candidate("egg", 90.0),))
    ] * 4
    verdict = rule.decide(split, 0.0)  # expected_cost_batch's doctest: 0.069
    assert verdict.queried is True and verdict.quantities["p_wrong"] == pytest.approx(0.069, 1e-3)
    assert resolve_rule("expected_cost_bite_batch") is ExpectedCostBiteBatch
    assert "expected_cost_bite_batch" in BEYOND_PAPER_RULES
    tags = ExpectedCostBiteBatch.tags
    assert tags.uses_batch and tags.plans_bite and tags.fits_bite and tags.knob == "cost_ratio"
    for module in ("m1", "m2"):
        assert "one_equals_many" in check_rule("expected_cost_bite_batch", module=module)


def test_it_runs_end_to_end_in_a_study_seed_with_its_frontier() -> None:
    spec = StudySpec(config=ProtocolConfig(rules=("expected_cost_bite_batch",)))
    (metrics,) = run_seeds(spec, (0,))
    points = metrics.frontier[(END_TO_END, "expected_cost_bite_batch")]
    # From many questions to none (16 items, both modules: at most 32; a unanimous
    # batch reads p ≈ 0.006, below even the smallest cost ratio, so it is never asked
    # and the most asking end stays below 32); asking more gains success.
    assert 10 <= points[0][1] < 32
    assert points[-1][1] == 0
    assert points[0][2] > points[-1][2]
