"""Operating points: Learn-then-Test worked by hand, the controller's path, the mix, the phase."""

from __future__ import annotations

import functools
import math

import numpy as np
import pytest

from biteask.backends.simulated.backend import SimulatedBackend
from biteask.errors import BiteaskInputError
from biteask.foods import load_catalog, load_dishes
from biteask.operating.controller import BudgetPacer, FixedPosition, KnobController
from biteask.operating.ladder import KnobLadder, item_coins
from biteask.operating.ltt import KnobCounts, choose, hb_p_value, positions
from biteask.operating.settings import OperatingSettings, parse_methods, parse_targets
from biteask.operating.steered import Steering, steered
from biteask.outputs import Vocabulary
from biteask.protocol.engine import Stage, simulate_runs
from biteask.protocol.run import ProtocolConfig, ProtocolResult, run_protocol
from biteask.protocol.samples import ModuleFeatures
from biteask.protocol.simulation import SimulationSettings
from biteask.rules import NeverQuery, Random, Rule1a, Rule2, TimestepFeatures
from biteask.rules.expected_cost import COST_RATIO_GRID, ExpectedCost
from biteask.rules.retry import AskAtRetry
from biteask.spec import END_TO_END, Scope
from biteask.workload import DecayingWorkload

# ------------------------------------------------------ Learn-then-Test ---


def binomial_cdf(k: int, n: int, p: float) -> float:
    return sum(math.comb(n, j) * p**j * (1 - p) ** (n - j) for j in range(k + 1))


def kl(a: float, b: float) -> float:
    first = a * math.log(a / b) if a > 0 else 0.0
    return first + (1 - a) * math.log((1 - a) / (1 - b))


def test_the_hoeffding_bentkus_p_value_by_hand() -> None:
    # No failure among 14 items at level 0.1: Hoeffding gives 0.9^14, Bentkus e·0.9^14.
    assert hb_p_value(0.0, 14, 0.1) == pytest.approx(0.9**14)
    # One failure in 50 at level 0.1: Hoeffding exp(−50·h₁(0.02, 0.1)) ≈ 0.0771 beats
    # Bentkus e·P(Bin(50, 0.1) ≤ 1) ≈ 0.0918.
    hoeffding = math.exp(-50 * kl(0.02, 0.1))
    bentkus = math.e * binomial_cdf(1, 50, 0.1)
    assert round(hoeffding, 4) == 0.0771 and round(bentkus, 4) == 0.0918
    assert hb_p_value(0.02, 50, 0.1) == pytest.approx(hoeffding)
    # A mean loss above the level is no evidence at all.
    assert hb_p_value(0.15, 50, 0.1) == 1.0


def test_ltt_on_a_tiny_calibration_set_tests_most_asking_first_and_stops_at_the_first_miss() -> (
    None
):
    # T = 1: each item is one decision, the loss is its failure, the level α = 0.2.
    # 30 items; rung 2 (most asking) never fails, rung 1 fails twice, rung 0 nine times.
    counts = [KnobCounts(30, 30, 9, 2.0), KnobCounts(30, 30, 2, 10.0), KnobCounts(30, 30, 0, 30.0)]
    # With two mixes a rung, the order is 2, 1.5, 1, 0.5, 0.
    assert positions(2.0, 2) == [2.0, 1.5, 1.0, 0.5, 0.0]
    # u = 2: no failure, p = min(0.8^30, e·0.8^30) = 0.8^30 ≈ 0.0012 ≤ 0.1: rejected.
    p_top = 0.8**30
    # u = 1.5: each item at rung 1 or 2 by a fair coin, expected failures 1 of 30:
    # min(exp(−30·h₁(1/30, 0.2)), e·P(Bin(30, 0.2) ≤ 1)) ≈ 0.0248: rejected.
    p_mix = min(math.exp(-30 * kl(1 / 30, 0.2)), math.e * binomial_cdf(1, 30, 0.2))
    # u = 1: 2 of 30: min(0.1202, e·P(Bin ≤ 2) = 0.1201) > 0.1: not rejected, testing stops.
    p_one = min(math.exp(-30 * kl(2 / 30, 0.2)), math.e * binomial_cdf(2, 30, 0.2))
    assert round(p_top, 4) == 0.0012 and round(p_mix, 4) == 0.0248 and round(p_one, 4) == 0.1201
    choice = choose(counts, target=0.8, timesteps=1, delta=0.1, mix_steps=2)
    assert choice.position == 1.5 and choice.certified and choice.tested == 3
    assert choice.p_value == pytest.approx(p_mix)
    # At δ = 0.2 u = 1 passes too; u = 0.5 (5.5 of 30 failures) does not.
    assert choose(counts, 0.8, 1, delta=0.2, mix_steps=2).position == 1.0


def test_ltt_with_too_few_items_certifies_nothing_and_runs_the_top_rung() -> None:
    # 14 perfect items at level 0.1 (T = 1, target 0.9): p = 0.9^14 ≈ 0.229 > 0.1.
    counts = [KnobCounts(14, 14, 3, 0.0), KnobCounts(14, 14, 0, 14.0)]
    choice = choose(counts, target=0.9, timesteps=1)
    assert (choice.position, choice.certified) == (1.0, False)
    assert choice.p_value == pytest.approx(0.9**14)


def test_ltt_rescales_an_items_loss_by_its_timesteps() -> None:
    # T = 3, α = 0.25: L = f − α·d lies in [−0.25, 2.25], rescaled by 2.5. Ten items, each
    # right at once (d = 1, f = 0): mean L = −0.25, rescaled 0; the level is 0.25/2.5 = 0.1.
    counts = [KnobCounts(10, 10, 0, 0.0)]
    choice = choose(counts, target=0.75, timesteps=3, delta=0.5)
    assert choice.p_value == pytest.approx(0.9**10)


def test_ltt_refuses_a_target_or_delta_out_of_range() -> None:
    counts = [KnobCounts(10, 10, 0, 0.0)]
    with pytest.raises(BiteaskInputError, match="--target-sr"):
        choose(counts, target=1.0, timesteps=1)
    with pytest.raises(BiteaskInputError, match="--delta"):
        choose(counts, target=0.5, timesteps=1, delta=0.0)


# ------------------------------------------------------- the controller ---


def test_the_controllers_knob_path_over_a_scripted_stream() -> None:
    controller = KnobController(target=0.75, gamma=1.0, position=2.0, top=3.0)
    path = [controller.position]
    # Failures climb γ(1 − α) = 0.75, successes step down γα = 0.25; a batch sums.
    for outcomes in ([True], [False], [False, False], [True, True], [True, False], [False] * 20):
        controller.observe(np.array(outcomes))
        path.append(controller.position)
    assert path == [2.0, 2.75, 2.5, 2.0, 3.5, 4.0, 0.0]
    # Above the top rung twice (3.5, 4.0): not capped, counted.
    assert controller.above_top == 2
    assert (controller.decisions, controller.failures) == (28, 4)
    # The bound: failures/D − α ≤ (u_end − u_start)/(γD): 4/28 − 0.25 ≤ −2/28 (not tight:
    # the clip at 0 cut the last step short).
    bound = controller.shortfall_bound()
    assert bound is not None and bound == pytest.approx(-2.0 / 28)
    assert bound >= 4 / 28 - 0.25


def test_the_controller_resumes_from_its_logged_state() -> None:
    controller = KnobController(target=0.6, gamma=0.5, position=1.0, top=4.0)
    controller.observe(np.array([True, False, True]))
    again = KnobController.from_state(controller.state())
    assert again == controller
    with pytest.raises(BiteaskInputError, match="controller state"):
        KnobController.from_state({"target": 0.6})


def test_the_controller_refuses_a_target_outside_0_1() -> None:
    with pytest.raises(BiteaskInputError, match="target SR"):
        KnobController(target=1.2)


# -------------------------------------------------------------- the mix ---


def test_a_ladder_is_ordered_by_the_rules_own_direction() -> None:
    assert KnobLadder.of(Random, "p", (0.5, 0.0, 0.1)).values == (0.0, 0.1, 0.5)
    # Rule 2 asks where G > w·ε: a larger ε asks less, so the ladder runs ε downwards.
    assert KnobLadder.of(Rule2, "epsilon", (0.1, 0.3)).values == (0.3, 0.1)
    assert KnobLadder.of(Rule1a, "epsilon", (0.3, 0.1)).values == (0.1, 0.3)
    assert KnobLadder.of(ExpectedCost, "cost_ratio", (0.1, 1.0)).values == (1.0, 0.1)
    assert KnobLadder.of(AskAtRetry, "k", (2, 3, 5)).values == (5.0, 3.0, 2.0)


def test_the_randomised_mix_of_two_knob_values() -> None:
    ladder = KnobLadder("p", (0.0, 0.2, 1.0))
    assert ladder.split(1.25) == (1, 0.25)
    # u = 1.25: an item's coin below 0.25 runs rung 2, else rung 1.
    assert ladder.rungs(1.25, np.array([0.1, 0.3, 0.24, 0.26])).tolist() == [2, 1, 2, 1]
    assert ladder.value_at(1.25) == pytest.approx(0.4)
    # Whole positions, and past the ends, run one rung.
    assert ladder.rungs(2.0, np.array([0.0, 0.99])).tolist() == [2, 2]
    assert ladder.rungs(-1.0, np.array([0.0])).tolist() == [0]
    # The coin reads the draw's trailing bits: draw · 2²⁶ mod 1.
    assert item_coins(np.array([0.5, 0.25 + 2.0**-27])).tolist() == [0.0, 0.5]
    # Over many seeded draws the share at the upper rung is the weight.
    coins = item_coins(np.random.default_rng(0).random(20_000))
    assert abs(float(np.mean(ladder.rungs(1.25, coins) == 2)) - 0.25) < 0.01


def flat(n: int, attempt: int = 1) -> TimestepFeatures:
    zeros, ids = np.zeros(n), np.zeros(n, dtype=np.int64)
    draws = np.random.default_rng(1).random(n)
    return TimestepFeatures(
        zeros,
        zeros,
        zeros,
        zeros,
        zeros,
        zeros,
        ids,
        ids,
        meal=np.arange(n),
        attempt=np.full(n, attempt),
        draw=draws,
    )


def test_a_steered_random_between_never_and_always_asks_at_the_mix_weight() -> None:
    ladder = KnobLadder("p", (0.0, 1.0))
    steering = Steering(ladder, FixedPosition(0.3))
    rule = steered([Random(p=0.0), Random(p=1.0)], steering)
    verdicts = rule.decide_many(flat(4000), np.zeros(4000))
    # Each item runs p = 1 (asked) with probability 0.3, p = 0 (never) otherwise.
    assert abs(float(verdicts.queried.mean()) - 0.3) < 0.03
    assert set(np.unique(verdicts.quantities["knob_value"]).tolist()) == {0.0, 1.0}
    # A retry keeps its item's rung (per item) unless the steering draws per decision.
    again = rule.decide_many(flat(4000, attempt=2), np.zeros(4000))
    assert np.array_equal(again.queried, verdicts.queried)


def test_a_steered_rule_without_meals_says_what_it_needs() -> None:
    rule = steered(
        [NeverQuery(), NeverQuery()], Steering(KnobLadder("k", (1.0, 2.0)), FixedPosition(0))
    )
    zeros, ids = np.zeros(2), np.zeros(2, dtype=np.int64)
    plain = TimestepFeatures(zeros, zeros, zeros, zeros, zeros, zeros, ids, ids)
    with pytest.raises(ValueError, match="meal, the attempt and the draw"):
        rule.decide_many(plain, zeros)


def test_the_engine_tells_a_steered_rule_every_timesteps_outcome() -> None:
    # One dish of three items, T = 3: item 0 right at once, item 1 wrong then right, item 2
    # wrong twice then right. A steered baseline never asks: 6 decisions, 3 failures.
    correct = np.array([[True, True, True], [False, True, True], [False, False, True]])
    full = np.full(correct.shape, 50.0)
    ids = np.zeros(correct.shape, dtype=np.int64)
    feats = TimestepFeatures(full, full, full, full, full * 0, full * 0, ids, ids, draw=full / 100)
    module = ModuleFeatures(feats, correct, correct, Vocabulary())
    controller = KnobController(target=0.5, gamma=1.0, position=0.0, top=1.0)
    rule = steered([NeverQuery(), NeverQuery()], Steering(KnobLadder("k", (1.0, 2.0)), controller))
    (outcome,) = simulate_runs(
        np.array([[0, 1, 2]]),
        [[Stage("m1", rule, module)]],
        DecayingWorkload(),
        "test",
        3,
        "module",
    )
    assert outcome.confusions[0].n == controller.decisions == 6
    assert outcome.confusions[0].fn == controller.failures == 3
    # Path: S (0 − 0.5 → 0), F (+0.5), S (0), F (0.5), F (1.0), S (0.5).
    assert controller.position == 0.5


# ----------------------------------------------------- the person's terms ---


def test_targets_and_methods_parse_and_refuse_clearly() -> None:
    scopes = ("m1", "m2", "end_to_end")
    assert parse_targets("m1=0.64,end_to_end=0.5", scopes) == (("m1", 0.64), ("end_to_end", 0.5))
    for bad, words in (
        ("m3=0.5", "SCOPE one of m1, m2, end_to_end"),
        ("m1", "SCOPE=SR"),
        ("m1=high", "a number in"),
        ("m1=1.0", r"in \(0, 1\)"),
        ("m1=0.5,m1=0.6", "two targets"),
        ("", "at least one"),
    ):
        with pytest.raises(BiteaskInputError, match=words):
            parse_targets(bad, scopes)
    assert parse_methods("ltt,adaptive") == ("ltt", "adaptive")
    with pytest.raises(BiteaskInputError, match="--operating"):
        parse_methods("oracle")
    with pytest.raises(BiteaskInputError, match="--delta"):
        OperatingSettings(targets=(("m1", 0.5),), delta=1.0)


# ------------------------------------------------------------ the phase ---


@functools.cache
def operated() -> ProtocolResult:
    catalog = load_catalog()
    settings = OperatingSettings(
        targets=(("m1", 0.64), ("end_to_end", 0.5)),
        methods=("ltt", "adaptive"),
        calibration_rounds=2,
        stream_rounds=2,
        holdout_items=30,
    )
    config = ProtocolConfig(
        rules=("baseline", "rule_2", "random", "oracle", "thinned_oracle", "expected_cost_bite"),
        epsilons=(0.1, 0.3, 0.5),
        settings=SimulationSettings(3, 4),
        seed=5,
        frontier=True,
        operating=settings,
    )
    return run_protocol(
        SimulatedBackend(catalog, seed=5), load_dishes(catalog), catalog, config, keep_tables=False
    )


def test_the_phase_runs_every_rule_with_a_knob_it_can_steer_in_each_targeted_scope() -> None:
    result = operated()
    assert result.operating is not None
    pairs = {(scope, rule) for scope, rule in result.operating.ltt}
    m1 = Scope.of("m1")
    # The baseline has no knob; the oracle's kin read the truth through the engine; a rule
    # that plans the bite runs per module only.
    assert pairs == {
        (m1, "rule_2"),
        (m1, "random"),
        (m1, "expected_cost_bite"),
        (END_TO_END, "rule_2"),
        (END_TO_END, "random"),
    }
    for scope, rule in pairs:
        for split in ("holdout", "test"):
            rungs, rounds = result.operating.rungs[(scope, rule, split)]
            assert len(rungs) == {"rule_2": 3, "random": 8}.get(rule, len(COST_RATIO_GRID))
            # 30 holdout items are three rounds of the 14 calibration items; two test rounds.
            assert rounds == (3 if split == "holdout" else 2)
            assert rungs[0].items == (42 if split == "holdout" else 32)


def test_ltts_outcome_is_the_weighted_sum_of_its_two_rungs_counts() -> None:
    result = operated()
    assert result.operating is not None
    ladder = KnobLadder.of(Random, "p", Random.tags.knob_grid)
    for (scope, rule, method, split), outcome in result.operating.outcomes.items():
        if method != "ltt" or rule != "random":
            continue
        rungs, _ = result.operating.rungs[(scope, rule, split)]
        lower, weight = ladder.split(outcome.position)
        upper = rungs[min(lower + 1, len(rungs) - 1)]
        assert outcome.counts == rungs[lower].mixed(upper, weight)


def test_the_phase_leaves_the_protocols_own_numbers_alone() -> None:
    result = operated()
    catalog = load_catalog()
    assert result.config.operating is not None
    from dataclasses import replace

    plain = run_protocol(
        SimulatedBackend(catalog, seed=5),
        load_dishes(catalog),
        catalog,
        replace(result.config, operating=None),
        keep_tables=False,
    )
    assert plain.operating is None
    assert plain.results == result.results and plain.end_to_end == result.end_to_end
    assert plain.frontier == result.frontier


# -------------------------------------------------------------- budget ---


def test_the_pacer_steers_the_wanted_questions_to_the_budget_per_meal() -> None:
    # Budget 2 a meal of 4 items: ρ = 0.5 questions per item.
    pacer = BudgetPacer(budget=2.0, items_per_meal=4.0, gamma=1.0, position=3.0)
    # Two items begin and the rule wants 2 questions: u += 1·(0.5·2 − 2) = −1.
    pacer.spend(items=2, questions=2)
    assert pacer.position == 2.0
    # A retry timestep: no item begins, one question wanted: −1.
    pacer.spend(items=0, questions=1)
    assert pacer.position == 1.0
    # Six items begin, none asked: +3; then five questions at once: clipped at 0.
    pacer.spend(items=6, questions=0)
    assert pacer.position == 4.0
    pacer.spend(items=0, questions=5)
    assert pacer.position == 0.0
    assert (pacer.items, pacer.questions) == (8, 8)
    with pytest.raises(BiteaskInputError, match="--question-budget"):
        BudgetPacer(budget=0.0, items_per_meal=4.0)


def test_a_meal_that_has_spent_its_budget_asks_no_more() -> None:
    ladder = KnobLadder("p", (0.0, 1.0))
    steering = Steering(ladder, FixedPosition(1.0), budget=2)
    rule = steered([Random(p=0.0), Random(p=1.0)], steering)
    asked = []
    for attempt in (1, 2, 3):
        features = flat(3, attempt)
        # Meals 0, 1, 2 each decide once a timestep; p = 1 wants a question every time.
        asked.append(rule.decide_many(features, np.zeros(3)).queried.tolist())
    assert asked == [[True] * 3, [True] * 3, [False] * 3]
    assert steering.asked_in_meal == {0: 2, 1: 2, 2: 2}
    # What the rule wanted (9) is what a pacer is told, not what was asked (6); three items
    # began (the first timestep's), counted by the leading module.
    assert steering.step_questions == 9 and steering.step_items == 3
