"""What this meal teaches (issue 18): per-meal outcome memory by the food the robot believes.

Hand-worked scripted meals, end to end (m1 names the food, m2 the action),
T = 3. Foods: 0 strawberry, 1 banana; actions: 0 skewer, 1 scoop. Every
decision below is worked out in the comments, then checked against the engine.
"""

from __future__ import annotations

from typing import ClassVar

import numpy as np

from biteask.backends.simulated.backend import SimulatedBackend
from biteask.foods import default_catalog, load_dishes
from biteask.outputs import FloatArray, Vocabulary
from biteask.protocol.answer_memory import FoodMemory, meal_verdicts
from biteask.protocol.decision_table import RunOutcome
from biteask.protocol.run import ProtocolConfig, ProtocolResult, run_protocol
from biteask.protocol.samples import ModuleFeatures
from biteask.protocol.simulation import Stage, simulate_runs
from biteask.rules import AlwaysQuery, NeverQuery, Rule, TimestepFeatures, Verdicts
from biteask.workload import DecayingWorkload

STRAWBERRY, BANANA = 0, 1
SKEWER, SCOOP = 0, 1
T = 3


def module(answers: list[list[int]], truth: list[int]) -> ModuleFeatures:
    """A module whose top answer at (item, timestep) is ``answers[item][t]``; right iff truth."""
    ids = np.array(answers, dtype=np.int64)
    full = np.full(ids.shape, 50.0)
    features = TimestepFeatures(full, full, full, full, full * 0, full * 0, ids, ids)
    right = ids == np.array(truth)[:, None]
    return ModuleFeatures(features, right, right, Vocabulary(), truth=np.array(truth))


class Spy(Rule):
    """Never asks; keeps what it saw of the meal, per call: (attempt, food_failures, food_asked)."""

    name = "spy"
    title = "SPY"
    colour = "black"
    seen: ClassVar[list[tuple[int, int, bool]]] = []

    def decide_many(self, features: TimestepFeatures, workload: FloatArray) -> Verdicts:
        assert features.food_failures is not None and features.food_asked is not None
        assert features.attempt is not None
        for a, f, asked in zip(
            features.attempt, features.food_failures, features.food_asked, strict=True
        ):
            self.seen.append((int(a), int(f), bool(asked)))
        return Verdicts(np.zeros(workload.shape, dtype=bool), self.common(workload))


def meal(
    m1: ModuleFeatures, m2: ModuleFeatures, rules: tuple[Rule, Rule], memory: bool
) -> RunOutcome:
    """One dish of all the scripted items, end to end (m2 told the truth is m2 again)."""
    n = m1.correct_single.shape[0]
    stages = [Stage("m1", rules[0], m1), Stage("m2", rules[1], m2, m2)]
    (outcome,) = simulate_runs(
        np.arange(n)[None], [stages], DecayingWorkload(), "test", T, "end_to_end", True, memory
    )
    return outcome


# Two strawberries. m1 names both right at once. m2 (told "strawberry") says scoop
# at A's first attempt (wrong: a strawberry is skewered), then skewer; at B scoop,
# scoop, skewer.
M1_TWO = module([[STRAWBERRY] * T, [STRAWBERRY] * T], [STRAWBERRY, STRAWBERRY])
M2_TWO = module([[SCOOP, SKEWER, SKEWER], [SCOOP, SCOOP, SKEWER]], [SKEWER, SKEWER])


def test_a_food_that_failed_earlier_in_the_meal_is_asked_about_with_memory() -> None:
    # Without memory nobody asks: A fails once (m2), then succeeds; B fails twice.
    plain = meal(M1_TWO, M2_TWO, (NeverQuery(), NeverQuery()), memory=False)
    assert (plain.end_to_end.timesteps, plain.end_to_end.successes) == (5, 2)
    assert plain.end_to_end.questions == 0
    # With memory: A is the same (nothing learned yet). A's failed attempt was at a
    # strawberry, so at B's first attempt m1 asks ("this food failed earlier"), and
    # m2, told "strawberry" by the person, asks too: B is done at once, 2 questions.
    kept = meal(M1_TWO, M2_TWO, (NeverQuery(), NeverQuery()), memory=True)
    assert (kept.end_to_end.timesteps, kept.end_to_end.successes) == (3, 2)
    assert kept.end_to_end.questions == 2
    m1_table, m2_table = kept.tables
    assert m1_table.queried.tolist() == [False, False, True]
    assert m1_table.quantities["food_failed"].tolist() == [0.0, 0.0, 1.0]
    assert m2_table.queried.tolist() == [False, False, True]


def test_the_rule_sees_the_food_history_with_or_without_memory() -> None:
    # The features are the rule's to read either way (the spy never asks, so with
    # memory on m1 and m2 ask at B, but only after the spy saw its features).
    for memory in (False, True):
        Spy.seen = []
        meal(M1_TWO, M2_TWO, (Spy(), Spy()), memory)
        # Call order: m1 then m2 at A t1, A t2, B t1 (, B t2, B t3 without memory).
        # A saw nothing; B saw A's one failed attempt at a strawberry; no one asked.
        expected = [(1, 0, False)] * 2 + [(2, 0, False)] * 2 + [(1, 1, False)] * 2
        if not memory:
            expected += [(2, 1, False)] * 2 + [(3, 1, False)] * 2
        assert Spy.seen == expected


def test_the_persons_action_for_the_same_food_is_used_at_the_next_item() -> None:
    # m2 asks always; m1 never. m2's answers do not matter: it asks.
    rules = (NeverQuery(), AlwaysQuery())
    # A: m2 asks "skewer the strawberry?": skewer. Without memory B is asked again.
    plain = meal(M1_TWO, M2_TWO, rules, memory=False)
    assert (plain.end_to_end.timesteps, plain.end_to_end.questions) == (2, 2)
    # With memory B's strawberry is skewered as the person said for A: not asked,
    # right (B is a strawberry too). One question instead of two.
    kept = meal(M1_TWO, M2_TWO, rules, memory=True)
    assert (kept.end_to_end.timesteps, kept.end_to_end.questions) == (2, 1)
    assert kept.end_to_end.successes == 2
    assert kept.tables[1].quantities["food_recalled"].tolist() == [0.0, 1.0]
    # A strawberry of this dish that is scooped (B's truth scoop): the answer for A
    # does not fit B. B t1: not asked, wrong, back to the plate; B t2 (a retry) the
    # rule decides again and asks: 3 timesteps, 2 questions.
    m2_other = module([[SCOOP] * T, [SKEWER] * T], [SKEWER, SCOOP])
    other = meal(M1_TWO, m2_other, rules, memory=True)
    assert (other.end_to_end.timesteps, other.end_to_end.questions) == (3, 2)
    assert other.tables[1].queried.tolist() == [True, False, True]


def test_the_food_is_the_one_the_robot_believes_not_the_truth() -> None:
    # A is a strawberry m1 takes for a banana at t1 (then right); B is a banana m1
    # names right; C a strawberry m1 names right. m2 fails A's first attempt only.
    m1 = module(
        [[BANANA, STRAWBERRY, STRAWBERRY], [BANANA] * T, [STRAWBERRY] * T],
        [STRAWBERRY, BANANA, STRAWBERRY],
    )
    m2 = module([[SCOOP, SKEWER, SKEWER], [SKEWER] * T, [SKEWER] * T], [SKEWER] * 3)
    Spy.seen = []
    meal(m1, m2, (Spy(), Spy()), memory=False)
    # A's failed attempt was believed a banana: B (a banana) sees 1, C (the strawberry
    # A truly was) sees 0.
    b_first, c_first = Spy.seen[4], Spy.seen[6]
    assert b_first == (1, 1, False) and c_first == (1, 0, False)


def test_an_item_teaches_only_from_the_next_item_on() -> None:
    memory = FoodMemory(1)
    meals, foods = np.array([0, 1]), np.array([STRAWBERRY, STRAWBERRY])
    memory.note_failures(meals[:1], foods[:1])
    memory.note_answers(0, meals, foods, np.array([False, True]), np.array([7, 8]))
    assert memory.recall(0, meals, foods)[0].tolist() == [0, 0]
    memory.next_item()
    failures, answers = memory.recall(0, meals, foods)
    # Meal 0 failed at a strawberry and was not answered; meal 1 was answered 8.
    assert failures.tolist() == [1, 0] and answers.tolist() == [-2, 8]
    # An unknown food (-1) is never found.
    assert memory.recall(0, meals, np.array([-1, -1]))[0].tolist() == [0, 0]


def test_meal_verdicts_without_the_food_history_is_a_clear_error() -> None:
    features = module([[0]], [0]).features
    try:
        meal_verdicts(features, Verdicts(np.array([False])), np.array([True]), None)
    except ValueError as error:
        assert "food_failures" in str(error)
    else:
        raise AssertionError("no error")


def test_m2_run_alone_does_not_know_the_food_and_learns_nothing_by_food() -> None:
    # m2 alone (module mode): its own answers are actions, not foods. A's failed
    # attempt teaches B nothing by food (before the fix B saw food_failures 1, the
    # failure counted under the action "scoop").
    Spy.seen = []
    stage = Stage("m2", Spy(), M2_TWO)
    simulate_runs(np.array([[0, 1]]), [[stage]], DecayingWorkload(), "test", T, "module")
    assert Spy.seen == [(1, 0, False), (2, 0, False), (1, 0, False), (2, 0, False), (3, 0, False)]


class FoodShy(Rule):
    """Asks iff this food failed at an earlier item of the meal; logs what it read."""

    name = "food_shy"
    title = "FOOD SHY"
    colour = "tab:olive"

    def decide_many(self, features: TimestepFeatures, workload: FloatArray) -> Verdicts:
        assert features.food_failures is not None and features.food_asked is not None
        logged = {
            "food_failures": features.food_failures.astype(np.float64),
            "food_asked": features.food_asked.astype(np.float64),
        }
        return Verdicts(features.food_failures > 0, {**logged, **self.common(workload)})


def food_shy(keep_tables: bool) -> ProtocolResult:
    catalog = default_catalog()
    config = ProtocolConfig(rules=("baseline", FoodShy))
    backend = SimulatedBackend(catalog, seed=1)
    return run_protocol(backend, load_dishes(catalog), catalog, config, keep_tables=keep_tables)


def test_the_metrics_only_run_fills_the_food_history_the_same_way() -> None:
    # Seed 1: on a test dish m1 names a food that failed at an earlier item (the
    # paper's dishes hold each food once, so only through a wrong answer of m1).
    full, lean = food_shy(True), food_shy(False)
    shy = [t for t in full.tables if t.rule == "food_shy" and t.mode == "end_to_end"]
    assert any(t.quantities["food_failures"].any() for t in shy)
    assert lean.results == full.results and lean.end_to_end == full.end_to_end
