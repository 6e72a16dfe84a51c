"""Querying rules of Section III-B, each on both sides of each boundary.

With the paper's m1 intervals, μ* = 93.62, σ* = 12.51, μ+ = 5.82, σ+ = 11.66:
I_TopConf = [81.11, 106.13] and I_SecondTopConf = [-5.84, 17.48]. Rule 1a asks
iff (c* ∉ I_TopConf or c* ∈ I_SecondTopConf) and w < ε, so on [0, 100] the only
place it stays silent is c* ∈ [81.11, 100].
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from biteask.calibration import ConfidenceIntervals, SuccessRateIntervals
from biteask.outputs import Candidate, ModuleOutput
from biteask.protocol.run import EPSILON_GRID
from biteask.rules import (
    RULE_NAMES,
    AlwaysQuery,
    NeverQuery,
    Rule1a,
    Rule1b,
    Rule2,
    TimestepFeatures,
    make_rule,
)
from biteask.workload import DecayingWorkload

M1 = ConfidenceIntervals(93.62, 12.51, 5.82, 11.66)


def single(confidence: float, token: str = "banana") -> list[ModuleOutput]:
    """One trial whose top candidate has ``confidence``."""
    return [ModuleOutput((Candidate(token, confidence),))]


def batch(confidences: list[float], token: str = "banana") -> list[ModuleOutput]:
    """One trial per confidence, all with the same top token."""
    return [ModuleOutput((Candidate(token, c),)) for c in confidences]


# ------------------------------------------------------------- intervals ---


def test_paper_m1_intervals_by_hand() -> None:
    low, high = M1.top_interval
    assert low == pytest.approx(81.11)
    assert high == pytest.approx(106.13)
    low2, high2 = M1.second_interval
    assert low2 == pytest.approx(-5.84)
    assert high2 == pytest.approx(17.48)


# --------------------------------------------------------------- Rule 1a ---

#: c* → does Rule 1a ask (when w < ε)?
RULE_1A_TRUTH_TABLE: list[tuple[float, bool, str]] = [
    (0.0, True, "inside I_SecondTopConf, outside I_TopConf"),
    (17.48, True, "upper end of I_SecondTopConf (closed), outside I_TopConf"),
    (17.49, True, "outside both intervals: still asks because it is outside I_TopConf"),
    (50.0, True, "outside both intervals"),
    (81.10, True, "just below I_TopConf"),
    (81.11, False, "lower end of I_TopConf (closed), outside I_SecondTopConf"),
    (81.12, False, "inside I_TopConf"),
    (93.62, False, "the mean"),
    (100.0, False, "inside I_TopConf (its top 106.13 is out of reach)"),
]


@pytest.mark.parametrize(("c_star", "asks", "why"), RULE_1A_TRUTH_TABLE)
def test_rule_1a_truth_table(c_star: float, asks: bool, why: str) -> None:
    rule = Rule1a(M1, epsilon=0.40)
    decision = rule.decide(single(c_star), workload=0.35)
    assert decision.queried is asks, why
    assert decision.rule == "rule_1a"
    assert decision.quantities["c_star"] == pytest.approx(c_star)
    assert decision.quantities["w"] == pytest.approx(0.35)
    assert decision.quantities["epsilon"] == pytest.approx(0.40)


def test_rule_1a_truth_table_vectorised() -> None:
    # The whole truth table in one decide_many call, at w = 0.35 < ε = 0.40:
    # the verdicts must be the table's own column, in order.
    c = np.array([row[0] for row in RULE_1A_TRUTH_TABLE])
    n = len(c)
    features = TimestepFeatures(
        c_star=c,
        c_bar_star=c,
        s_top=np.ones(n),
        sigma_top=np.zeros(n),
        s_second=np.zeros(n),
        sigma_second=np.zeros(n),
        top_id=np.zeros(n, dtype=np.int64),
        majority_id=np.zeros(n, dtype=np.int64),
    )
    verdicts = Rule1a(M1, epsilon=0.40).decide_many(features, np.full(n, 0.35))
    assert verdicts.queried.tolist() == [row[1] for row in RULE_1A_TRUTH_TABLE]


@pytest.mark.parametrize("c_star", [0.0, 17.48, 81.10])
def test_rule_1a_workload_equal_to_epsilon_never_asks(c_star: float) -> None:
    rule = Rule1a(M1, epsilon=0.40)
    assert rule.decide(single(c_star), workload=0.40).queried is False
    assert rule.decide(single(c_star), workload=0.41).queried is False
    just_below = math.nextafter(0.40, 0.0)
    assert rule.decide(single(c_star), workload=just_below).queried is True
    assert rule.decide(single(c_star), workload=0.39).queried is True
    assert rule.decide(single(c_star), workload=0.0).queried is True


def test_rule_1a_epsilon_one_and_full_workload() -> None:
    rule = Rule1a(M1, epsilon=1.0)
    assert rule.decide(single(50.0), workload=0.99).queried is True
    assert rule.decide(single(50.0), workload=1.0).queried is False


def test_rule_1a_looks_at_the_first_trial_only() -> None:
    # First trial 90 (typical), the rest atypical: Rule 1a stays silent.
    outputs = batch([90.0] + [50.0] * 9)
    decision = Rule1a(M1, epsilon=0.40).decide(outputs, workload=0.35)
    assert decision.queried is False
    assert decision.quantities["c_star"] == pytest.approx(90.0)


def test_first_label_question_at_epsilon_035_is_not_asked() -> None:
    """The default first food-label question costs w = 0.35: asked from ε = 0.40, not 0.35.

    (w < ε is strict, and 0.2 + 0.15 must compare as 0.35, not 0.35000000000000003.)
    """
    w_label = DecayingWorkload().predict("label", 0, [])
    w_action = DecayingWorkload().predict("action", 0, [])
    assert (w_label, w_action) == (0.35, 0.30)
    eps_035, eps_040 = EPSILON_GRID[6], EPSILON_GRID[7]
    assert (eps_035, eps_040) == (0.35, 0.40)
    atypical = single(50.0)
    assert Rule1a(M1, eps_035).decide(atypical, w_label).queried is False
    assert Rule1a(M1, eps_040).decide(atypical, w_label).queried is True
    assert Rule1a(M1, EPSILON_GRID[5]).decide(atypical, w_action).queried is False  # ε = 0.30
    assert Rule1a(M1, eps_035).decide(atypical, w_action).queried is True


# --------------------------------------------------------------- Rule 1b ---


def test_rule_1b_mean_just_below_the_top_interval_asks() -> None:
    # (81.00·5 + 81.20·5) / 10 = 81.10 < 81.11; the first trial (81.00) is irrelevant.
    outputs = batch([81.00, 81.20] * 5)
    decision = Rule1b(M1, epsilon=0.40).decide(outputs, workload=0.35)
    assert decision.queried is True
    assert decision.rule == "rule_1b"
    assert decision.quantities["c_bar_star"] == pytest.approx(81.10)
    assert decision.quantities["w"] == pytest.approx(0.35)
    assert decision.quantities["epsilon"] == pytest.approx(0.40)


def test_rule_1b_mean_just_inside_the_top_interval_does_not_ask() -> None:
    # (81.02·5 + 81.22·5) / 10 = 81.12 ∈ I_TopConf.
    outputs = batch([81.02, 81.22] * 5)
    decision = Rule1b(M1, epsilon=0.40).decide(outputs, workload=0.35)
    assert decision.queried is False
    assert decision.quantities["c_bar_star"] == pytest.approx(81.12)


def test_rule_1b_uses_the_mean_where_rule_1a_uses_the_first_trial() -> None:
    # First trial 90 (typical) but mean (90 + 9·80) / 10 = 81.0 (atypical).
    outputs = batch([90.0] + [80.0] * 9)
    assert Rule1a(M1, 0.40).decide(outputs, 0.35).queried is False
    d = Rule1b(M1, 0.40).decide(outputs, 0.35)
    assert d.queried is True
    assert d.quantities["c_bar_star"] == pytest.approx(81.0)
    # And the other way round: first trial atypical, mean typical.
    outputs = batch([50.0] + [95.0] * 9)  # mean 90.5
    assert Rule1a(M1, 0.40).decide(outputs, 0.35).queried is True
    assert Rule1b(M1, 0.40).decide(outputs, 0.35).queried is False


def test_rule_1b_respects_strict_workload_threshold() -> None:
    outputs = batch([81.00, 81.20] * 5)
    assert Rule1b(M1, 0.40).decide(outputs, 0.40).queried is False
    assert Rule1b(M1, 0.40).decide(outputs, math.nextafter(0.40, 0.0)).queried is True


# ---------------------------------------------------------------- Rule 2 ---

SKEWER_FIRST = ModuleOutput((Candidate("skewer", 80.0), Candidate("scoop", 15.0)))
SCOOP_FIRST = ModuleOutput((Candidate("scoop", 55.0), Candidate("skewer", 40.0)))


@pytest.mark.parametrize("workload", [0.0, 0.2, 0.35, 1.0])
@pytest.mark.parametrize("epsilon", [0.05, 0.5, 1.0])
def test_rule_2_unanimous_batch_never_asks(workload: float, epsilon: float) -> None:
    # s* = 1, σ* = 0, s+ = 0, σ+ = 0 → G = (0 + 0) − (1 − 0) = −1 ≤ w·ε.
    decision = Rule2(epsilon).decide([SKEWER_FIRST] * 10, workload)
    assert decision.queried is False
    assert decision.quantities["G"] == pytest.approx(-1.0)
    assert decision.quantities["w"] == pytest.approx(workload)
    assert decision.quantities["epsilon"] == pytest.approx(epsilon)


def test_rule_2_eight_two_split_gap_is_point_two() -> None:
    # s* = 0.8, σ* = sqrt(0.8·0.2) = 0.4, s+ = 0.2, σ+ = 0.4 → G = 0.6 − 0.4 = 0.2.
    decision = Rule2(0.5).decide([SKEWER_FIRST] * 8 + [SCOOP_FIRST] * 2, 0.3)
    assert decision.quantities["G"] == pytest.approx(0.2)
    assert decision.queried is True  # 0.2 > 0.3·0.5 = 0.15


@pytest.mark.parametrize(
    ("workload", "epsilon", "asks"),
    [
        (0.4, 0.5, False),  # w·ε = 0.2 = G: strict >, no query
        (0.39, 0.5, True),  # w·ε = 0.195 < 0.2
        (0.41, 0.5, False),  # w·ε = 0.205 > 0.2
        (0.5, 0.4, False),  # w·ε = 0.2 again, the other way round
        (0.2, 1.0, False),  # w·ε = 0.2
        (0.0, 0.05, True),  # w·ε = 0
    ],
)
def test_rule_2_boundary_at_w_times_epsilon(workload: float, epsilon: float, asks: bool) -> None:
    outputs = [SKEWER_FIRST] * 8 + [SCOOP_FIRST] * 2
    assert Rule2(epsilon).decide(outputs, workload).queried is asks


def test_rule_2_order_of_trials_does_not_matter() -> None:
    outputs = [SCOOP_FIRST, SKEWER_FIRST] * 1 + [SKEWER_FIRST] * 7 + [SCOOP_FIRST]
    decision = Rule2(0.5).decide(outputs, 0.4)
    assert decision.quantities["G"] == pytest.approx(0.2)
    assert decision.queried is False


def test_rule_2_five_five_split() -> None:
    # Tie: majority is the first seen top ("skewer"). s* = 0.5, σ* = 0.5, s+ = 0.5, σ+ = 0.5
    # → G = 1.0 − 0.0 = 1.0 > w·ε for every w, ε ≤ 1 except w·ε = 1.
    outputs = [SKEWER_FIRST, SCOOP_FIRST] * 5
    decision = Rule2(1.0).decide(outputs, 0.99)
    assert decision.quantities["G"] == pytest.approx(1.0)
    assert decision.queried is True
    assert Rule2(1.0).decide(outputs, 1.0).queried is False


# -------------------------------------------------------- baseline/always ---


@settings(max_examples=50, deadline=None)
@given(
    confidence=st.floats(0.0, 100.0, allow_nan=False),
    workload=st.floats(0.0, 1.0, allow_nan=False),
)
def test_never_and_always(confidence: float, workload: float) -> None:
    outputs = single(confidence)
    never = NeverQuery().decide(outputs, workload)
    always = AlwaysQuery().decide(outputs, workload)
    assert never.queried is False
    assert always.queried is True
    assert never.quantities["w"] == pytest.approx(workload)
    assert "epsilon" not in never.quantities


def test_decide_many_matches_decide_for_rule_1a() -> None:
    rule = Rule1a(M1, epsilon=0.40)
    confidences = [c for c, _, _ in RULE_1A_TRUTH_TABLE]
    nan = np.full(len(confidences), np.nan)
    zeros = np.zeros(len(confidences))
    ids = np.zeros(len(confidences), dtype=np.int64)
    features = TimestepFeatures(np.asarray(confidences), nan, zeros, zeros, zeros, zeros, ids, ids)
    verdicts = rule.decide_many(features, np.full(len(confidences), 0.35))
    assert verdicts.queried.tolist() == [asks for _, asks, _ in RULE_1A_TRUTH_TABLE]


# ------------------------------------------------------------ validation ---


@pytest.mark.parametrize("epsilon", [0.0, -0.1, 1.5, float("nan"), float("inf")])
def test_epsilon_outside_unit_interval_is_rejected(epsilon: float) -> None:
    with pytest.raises(ValueError, match="epsilon"):
        Rule1a(M1, epsilon)
    with pytest.raises(ValueError, match="epsilon"):
        Rule1b(M1, epsilon)
    with pytest.raises(ValueError, match="epsilon"):
        Rule2(epsilon)


def test_epsilon_one_is_allowed_and_grid_values_are_clean() -> None:
    assert Rule1a(M1, 1.0).epsilon == 1.0
    assert Rule2(1.0).epsilon == 1.0
    assert Rule2(0.05 * 7).epsilon == 0.35  # not 0.35000000000000003


def test_make_rule_by_name() -> None:
    assert isinstance(make_rule("baseline", None, None), NeverQuery)
    assert isinstance(make_rule("always", None, None), AlwaysQuery)
    assert isinstance(make_rule("rule_1a", 0.4, M1), Rule1a)
    r1b = make_rule("rule_1b", 0.4, M1)
    assert isinstance(r1b, Rule1b)
    assert r1b.tags.uses_batch is True
    assert isinstance(make_rule("rule_2", 0.05, None), Rule2)
    with pytest.raises(ValueError):
        make_rule("rule_1a", None, M1)
    with pytest.raises(ValueError):
        make_rule("rule_1b", 0.4, None)
    with pytest.raises(ValueError):
        make_rule("rule_2", None, None)


def test_make_rule_unknown_name_lists_the_choices() -> None:
    with pytest.raises(ValueError, match="rule_3") as info:
        make_rule("rule_3", 0.4, M1)
    for name in RULE_NAMES:
        assert name in str(info.value)


def test_decide_rejects_bad_input() -> None:
    with pytest.raises(ValueError):
        Rule1a(M1, 0.4).decide([], 0.3)
    with pytest.raises(ValueError):
        Rule1a(M1, 0.4).decide(single(50.0), 1.5)
    with pytest.raises(ValueError):
        Rule2(0.4).decide(single(50.0), -0.1)


# ------------------------------------------------ hand-worked batches ---

#: Ten trials by hand, with the paper's m1 intervals (I_TopConf = [81.11, 106.13],
#: I_SecondTopConf = [-5.84, 17.48]). Each row: the trials' (top token, top
#: confidence, second token, second confidence), then what the rules must see.
#:
#: A) 7 × (banana 90, apple 8), 3 × (apple 60, banana 30):
#:    majority banana; top-token success s* = 7/10 = 0.7, σ* = √(0.7·0.3) = 0.458258;
#:    second token apple succeeds as top in 3 of 10: s+ = 0.3, σ+ = 0.458258;
#:    G = (0.3 + 0.458258) − (0.7 − 0.458258) = 0.516515;
#:    c̄* = (7·90 + 3·60)/10 = 81.0 < 81.11, so Rule 1b asks (w < ε);
#:    c* = 90 (first trial) ∈ I_TopConf, so Rule 1a is silent.
#: B) 10 × (banana 95, apple 3): s* = 1, σ* = 0, s+ = 0, σ+ = 0, G = −1;
#:    c̄* = 95 ∈ I_TopConf: no rule asks.
HAND_BATCHES = {
    "A": ([("banana", 90.0, "apple", 8.0)] * 7 + [("apple", 60.0, "banana", 30.0)] * 3),
    "B": [("banana", 95.0, "apple", 3.0)] * 10,
}


def hand_batch(name: str) -> list[ModuleOutput]:
    return [
        ModuleOutput((Candidate(t1, c1), Candidate(t2, c2)))
        for t1, c1, t2, c2 in HAND_BATCHES[name]
    ]


def test_rule_quantities_on_hand_worked_batches() -> None:
    a = hand_batch("A")
    sr = SuccessRateIntervals.from_outputs(a)
    assert sr.majority_token == "banana"
    assert sr.s_top == pytest.approx(0.7)
    assert sr.s_second == pytest.approx(0.3)
    assert sr.sigma_top == pytest.approx(0.458258, abs=1e-6)
    assert sr.sigma_second == pytest.approx(0.458258, abs=1e-6)
    d2 = Rule2(0.5).decide(a, workload=0.4)
    assert d2.quantities["G"] == pytest.approx(0.516515, abs=1e-6)
    # G 0.516515 > w·ε = 0.2: asks; at w·ε = 0.52 (w = 1, ε = 0.52) it would not.
    assert d2.queried is True
    assert Rule2(0.52).decide(a, workload=1.0).queried is False
    d1b = Rule1b(M1, 0.40).decide(a, workload=0.35)
    assert d1b.quantities["c_bar_star"] == pytest.approx(81.0)
    assert d1b.queried is True
    assert Rule1b(M1, 0.40).decide(a, workload=0.40).queried is False  # w < ε is strict
    d1a = Rule1a(M1, 0.40).decide(a, workload=0.35)
    assert (d1a.quantities["c_star"], d1a.queried) == (90.0, False)

    b = hand_batch("B")
    assert Rule2(0.05).decide(b, workload=0.0).quantities["G"] == pytest.approx(-1.0)
    assert Rule2(0.05).decide(b, workload=0.0).queried is False
    assert Rule1b(M1, 0.40).decide(b, workload=0.0).queried is False


M2 = ConfidenceIntervals(93.64, 13.72, 5.24, 11.20)


@pytest.mark.parametrize(
    ("c_star", "asks"),
    [(16.44, True), (16.45, True), (79.91, True), (79.92, False), (100.0, False)],
)
def test_rule_1a_with_paper_m2_intervals(c_star: float, asks: bool) -> None:
    # I_TopConf = [79.92, 107.36], I_SecondTopConf = [-5.96, 16.44].
    assert Rule1a(M2, 0.45).decide(single(c_star, "skewer"), 0.30).queried is asks
