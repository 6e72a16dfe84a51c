"""expected_cost_bite with the robot as a third cause of a failed bite, and its calibration.

Worked by hand, on the models of ``tests/test_expected_cost_bite.py``: p₁ =
0.025 and p₂ = p₂′ = 0.25 at any c*, persistence 0.8; here the robot lands a
right bite with s = 0.5.

* A retry where both answers repeat the failed bite: it failed with 1 − 0.975
  · 0.75 · 0.5 = 0.634375. Blame: m1 0.025/0.634375 = 0.039409, m2
  0.25/0.634375 = 0.394089, the robot 0.365625/0.634375 = 0.576355. r₁ = 0.8
  · 0.039409 + 0.2 · 0.025 = 0.036527.
  - P(fails | ∅) = (1 − 0.576355)(0.8 + 0.2 · 0.634375) + 0.576355 · 0.5 =
    0.680844: a module's failure persists, the robot's cause does not.
  - P(fails | m1) = (1 − 0.039409 − 0.576355)(0.8 + 0.2 · 0.625) + 0.039409 ·
    0.625 + 0.576355 · 0.5 = 0.668227 (m2, told the true label, fails with
    0.25 + 0.75 · 0.5 = 0.625 counting the slip).
  - P(fails | m2) = 0.036527 + 0.963473 · 0.5 = 0.518264; P(fails | both) = 0.5.
  - At cost 0.3, J = 0.680844, 0.968227, 0.818264, 1.1: nobody asks. With s =
    1 the same retry plans m2's question (J(m2) = 0.3794 is least).
  - m2's turn, m1 acted: asking m2 saves 0.680844 − 0.518264 = 0.162580 <
    0.3, so m2 acts too (with s = 1 it saves 0.7743 and asks).
* After m2 asked about the item (so m2 was right then), at the third attempt
  (two failures): m1 or the robot failed, and the robot slipped at both with
  0.5² = 0.25, so b₁ = 0.025/(0.025 + 0.975 · 0.25) = 0.093023, r₁ = 0.8 ·
  0.093023 + 0.005 = 0.079419 (with s = 1: 0.805).
* m2's turn, m1 asked at the retry and m2 repeats its failed answer: m2 or
  the robot failed, b₂ = 0.25/(0.25 + 0.75 · 0.5) = 0.4, r₂ = 0.8 · 0.4 + 0.2 ·
  0.25 = 0.37, and asking saves r₂ · s = 0.185 (< 0.2: m2 acts).
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from biteask.backends.simulated.backend import SimulatedBackend
from biteask.backends.simulated.profile import load_simulator_profile
from biteask.calibration import CalibrationData, DetectorFit, ExecutionTrials, ModuleCalibration
from biteask.foods import default_catalog, load_dishes
from biteask.outputs import Candidate, ModuleOutput, OutputArrays, Vocabulary
from biteask.protocol.run import ProtocolConfig, SplitView
from biteask.protocol.runner import ProtocolRun
from biteask.robot.execution import ExecutionTable
from biteask.robot.execution_trials import TRIALS_PER_ACTION, draw_execution_trials
from biteask.robot.fork_report import ForkReportModel
from biteask.rules import ExpectedCostBite, ItemHistory, TimestepFeatures
from biteask.spec import M1, M2, Split
from biteask.workload import DecayingWorkload

HALF = 0.5


def _calibration(right: list[bool], answer: str = "banana") -> ModuleCalibration:
    vocab = Vocabulary()
    outputs = [ModuleOutput((Candidate(answer, 90.0),)) for _ in right]
    arrays = OutputArrays.from_outputs(outputs, vocab)
    ids = [f"i{k}" for k in range(len(right))]
    return ModuleCalibration.from_arrays(ids, arrays, [answer] * len(ids), np.array(right))


def _logit(p: float) -> float:
    return math.log(p / (1.0 - p))


def _fitted(cost_ratio: float, success: float | None) -> ExpectedCostBite:
    """p₁ = 0.025, p₂ = p₂′ = 0.25 at any c*; the robot lands a right bite with ``success``."""
    data = CalibrationData(_calibration([True] * 38), _calibration([True] * 8 + [False] * 2))
    rule = ExpectedCostBite(cost_ratio=cost_ratio).fit_bite(data, "m1")
    rule.models_ = ((_logit(0.025), 0.0), (_logit(0.25), 0.0))
    rule.model_ = rule.models_[0]
    rule.m2_told_risk_ = 0.25
    if success is not None:
        rule.robot_success_, rule.robot_mean_ = np.array([success]), success
    return rule


def _features(history: ItemHistory) -> TimestepFeatures:
    zeros, ids = np.zeros(1), np.zeros(1, dtype=np.int64)
    plain = TimestepFeatures(np.full(1, 90.0), zeros, zeros, zeros, zeros, zeros, ids, ids)
    return plain.with_history(history.arrays())


REPEAT = ItemHistory(attempt=2, failures=1, repeats_failure=True)


def test_a_repeated_retry_shares_the_blame_with_a_robot_that_slips() -> None:
    rule = _fitted(0.3, HALF)
    risks = rule.unheard(_features(REPEAT))
    assert float(risks.b1[0]) == pytest.approx(0.039409, abs=1e-6)
    assert float(risks.robot[0]) == pytest.approx(0.576355, abs=1e-6)
    assert float(risks.r1[0]) == pytest.approx(0.036527, abs=1e-6)
    assert float(rule.fails_acting(risks)[0]) == pytest.approx(0.680844, abs=1e-6)
    assert float(rule.fails_asking_m1(risks)[0]) == pytest.approx(0.668227, abs=1e-6)
    verdicts = rule.first(_features(REPEAT), np.zeros(1))
    assert float(verdicts.quantities["option"][0]) == 0.0  # nobody asks
    assert float(verdicts.quantities["J"][0]) == pytest.approx(0.680844, abs=1e-6)
    assert verdicts.queried.tolist() == [False]
    sure = _fitted(0.3, None).first(_features(REPEAT), np.zeros(1))
    assert float(sure.quantities["option"][0]) == 2.0  # a robot that never slips: ask m2


def test_m2_acts_at_that_retry_when_the_robot_may_have_slipped() -> None:
    no = np.array([False])
    slippy = _fitted(0.3, HALF).second(_features(REPEAT), no, _features(REPEAT), np.zeros(1))
    assert float(slippy.quantities["gain"][0]) == pytest.approx(0.162580, abs=1e-6)
    assert slippy.queried.tolist() == [False]
    sure = _fitted(0.3, None).second(_features(REPEAT), no, _features(REPEAT), np.zeros(1))
    assert sure.queried.tolist() == [True]


def test_after_m2_asked_the_robot_shares_m1s_blame() -> None:
    third = ItemHistory(attempt=3, failures=2, repeats_failure=True)
    risks = _fitted(0.3, HALF).unheard(_features(third), np.array([True]))
    assert float(risks.r1[0]) == pytest.approx(0.079419, abs=1e-6)
    assert float(_fitted(0.3, None).unheard(_features(third), np.array([True])).r1[0]) == (
        pytest.approx(0.805)
    )


def test_a_confirmed_label_leaves_m2_or_the_robot_to_blame() -> None:
    yes = np.array([True])
    verdicts = _fitted(0.2, HALF).second(_features(REPEAT), yes, _features(REPEAT), np.zeros(1))
    assert float(verdicts.quantities["p_wrong"][0]) == pytest.approx(0.37)
    assert float(verdicts.quantities["gain"][0]) == pytest.approx(0.185)
    assert verdicts.queried.tolist() == [False]


def test_the_robot_s_success_is_read_by_m2_s_answer() -> None:
    data = CalibrationData(_calibration([True] * 4), _calibration([True] * 4, answer="skewer"))
    trials = ExecutionTrials(
        ("skewer",) * 4 + ("scoop",) * 2, ("banana",) * 6, np.array([1, 1, 1, 0, 0, 0], bool)
    )
    rule = ExpectedCostBite().fit_bite(data.with_executions(trials), "m2")
    # skewer: (3 + 1)/(4 + 2); scoop: (0 + 1)/(2 + 2); their mean before m2 answers.
    assert rule.success_of(np.array([0]), (1,)).tolist() == pytest.approx([4 / 6])
    assert rule.success_of(None, (2,)).tolist() == pytest.approx([(4 / 6 + 1 / 4) / 2] * 2)
    assert rule.success_of(np.array([-1]), (1,)).tolist() == pytest.approx([(4 / 6 + 0.25) / 2])
    plain = ExpectedCostBite().fit_bite(data, "m2")
    assert plain.success_of(np.array([0]), (1,)).tolist() == [1.0]


def test_the_robot_s_calibration_counts_right_bites_per_action() -> None:
    catalog = default_catalog()
    table = ExecutionTable({"skewer": 0.0, "scoop": 1.0, "twirl": 0.5})
    trials = draw_execution_trials(table, catalog, seed=7)
    assert len(trials.actions) == TRIALS_PER_ACTION * len(catalog.actions)
    for action in catalog.actions:
        foods = [f for f, a in zip(trials.foods, trials.actions, strict=True) if a == action]
        assert all(catalog.action_of(food) == action for food in foods)
    rates = trials.success_rates()
    assert rates["skewer"] == pytest.approx(1 / 32)
    assert rates["scoop"] == pytest.approx(31 / 32)
    assert 0.2 < rates["twirl"] < 0.8
    again = draw_execution_trials(table, catalog, seed=7)
    assert again.succeeded.tolist() == trials.succeeded.tolist()
    other = draw_execution_trials(table, catalog, seed=8)
    assert other.succeeded.tolist() != trials.succeeded.tolist()


def test_a_run_calibrates_the_robot_only_where_it_can_slip() -> None:
    catalog = default_catalog()
    dishes = load_dishes(catalog)
    calibration = tuple(SplitView(dishes, Split.CALIBRATION))
    for profile, expected in (("paper", None), ("paper-slips", TRIALS_PER_ACTION * 3)):
        backend = SimulatedBackend(catalog, load_simulator_profile(catalog, profile), seed=0)
        config = ProtocolConfig(seed=0, rules=("expected_cost_bite",))
        run = ProtocolRun(
            backend,
            catalog,
            config,
            DecayingWorkload(),
            lambda _l, _s: None,
            np.random.default_rng(0),
        )
        run.calibrate(calibration, keep_datasets=False)
        executions = run.intervals.executions
        assert (None if executions is None else len(executions.actions)) == expected
        rule: ExpectedCostBite = run.rule(M1, "expected_cost_bite", 0.2)  # type: ignore[assignment]
        if executions is None:
            assert rule.robot_success_ is None
        else:  # the rule's s per action is the trials' (landed + 1) / (tried + 2)
            rates = executions.success_rates()
            tokens = run.intervals.of(M2).outputs.vocabulary.tokens
            assert rule.robot_success_ is not None
            assert dict(zip(tokens, rule.robot_success_.tolist(), strict=True)) == rates


def test_a_full_fork_after_a_failed_bite_blames_m1_and_an_empty_one_clears_it() -> None:
    # The detector reads a full fork as Beta(8, 2), an empty one as Beta(2, 8); q = 0.5.
    # A report of 0.6: λ = 0.5 · (0.6/0.4)^6 + 0.5 = 6.1953; of 0.1: λ = 0.5 + 0.5 · (1/9)^6.
    rule = _fitted(0.3, HALF)
    rule.detector_ = DetectorFit((8.0, 2.0), (2.0, 8.0))
    fail = 0.634375  # 1 − 0.975 · 0.75 · 0.5, as above
    for report, lam in ((0.6, 0.5 * 1.5**6 + 0.5), (0.1, 0.5 + 0.5 / 9**6)):
        history = ItemHistory(attempt=2, failures=1, repeats_failure=True, fork_report=report)
        risks = rule.unheard(_features(history))
        whole = 0.025 * lam + fail - 0.025
        assert float(risks.b1[0]) == pytest.approx(0.025 * lam / whole)
        assert float(risks.robot[0]) == pytest.approx(0.365625 / whole)
    # No report (NaN, a first attempt's) leaves the blame as without a detector.
    plain = ItemHistory(attempt=2, failures=1, repeats_failure=True, fork_report=float("nan"))
    assert float(rule.unheard(_features(plain)).b1[0]) == pytest.approx(0.039409, abs=1e-6)


def test_the_detector_is_learned_from_the_robot_s_own_trials() -> None:
    catalog = default_catalog()
    table = ExecutionTable({"skewer": 0.5, "scoop": 0.5, "twirl": 0.5}, report=ForkReportModel())
    trials = draw_execution_trials(table, catalog, seed=3)
    assert trials.reports is not None
    fit = trials.detector()
    assert fit is not None
    # The profile's detector: full forks read Beta(4.8, 1.2) (mean 0.8), empty Beta(1.2, 4.8).
    full_mean = fit.full[0] / sum(fit.full)
    empty_mean = fit.empty[0] / sum(fit.empty)
    assert full_mean == pytest.approx(0.8, abs=0.08) and empty_mean == pytest.approx(0.2, abs=0.08)
    assert (
        draw_execution_trials(ExecutionTable({"skewer": 0.5}), catalog, seed=3).detector() is None
    )
    # Too few of a kind (every bite lands): no fit rather than a made-up one.
    landed = ExecutionTable({"skewer": 1.0, "scoop": 1.0, "twirl": 1.0}, report=ForkReportModel())
    assert draw_execution_trials(landed, catalog, seed=3).detector() is None


def test_a_live_session_on_a_slipping_profile_calibrates_its_robot_as_a_run_does() -> None:
    from biteask.live.session_setup import fit_rules

    catalog = default_catalog()
    dishes = load_dishes(catalog)
    for profile, calibrated in (("paper", False), ("paper-slips", True)):
        backend = SimulatedBackend(catalog, load_simulator_profile(catalog, profile), seed=5)
        fitted = fit_rules({"m1": ExpectedCostBite()}, backend, dishes, catalog, seed=5)
        rule = fitted["m1"]
        assert isinstance(rule, ExpectedCostBite)
        assert (rule.robot_success_ is not None) is calibrated
        if calibrated:  # the same trials as the offline run of that profile and seed
            table = load_simulator_profile(catalog, profile).execution
            assert table is not None
            rates = draw_execution_trials(table, catalog, 5).success_rates()
            assert rule.robot_success_ is not None
            assert sorted(rule.robot_success_.tolist()) == sorted(rates.values())
            assert rule.detector_ is not None  # paper-slips' trials keep their reports
