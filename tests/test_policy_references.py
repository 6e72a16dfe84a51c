"""References that are policies (issue 25): the thinned oracle and perfect blame.

Hand-worked: the thinned oracle's curve over f on a dish of three items with
known wrong answers; perfect blame on a scripted bite where m2 failed at the
first attempt (it asks m2 at the second, not m1), where m1 failed (it asks
m1), and alone on one module (every retry). Then both in a protocol run: the
frontier holds each over its grid, the thinned oracle's ends are the baseline
and the oracle.
"""

from __future__ import annotations

import numpy as np
import pytest

from biteask.backends.simulated.backend import SimulatedBackend
from biteask.errors import BiteaskInputError
from biteask.foods import load_catalog, load_dishes
from biteask.live.session_data import SessionSettings
from biteask.live.session_setup import build_rules
from biteask.metrics import Confusion
from biteask.outputs import Vocabulary
from biteask.protocol.decision_table import RunOutcome
from biteask.protocol.run import ProtocolConfig, run_protocol
from biteask.protocol.samples import ModuleFeatures
from biteask.protocol.simulation import SimulationSettings, Stage, simulate_runs
from biteask.rules import (
    REFERENCE_RULES,
    Oracle,
    PerfectBlame,
    QueryRule,
    ThinnedOracle,
    TimestepFeatures,
    check_rule,
)
from biteask.rules.base import tags_of
from biteask.rules.reference import FRACTION_GRID
from biteask.rules.registry import BUILTIN_RULES
from biteask.spec import END_TO_END, Scope
from biteask.workload import DecayingWorkload

T = 3


def module(answers: list[list[int]], truth: list[int], draws: list[list[float]]) -> ModuleFeatures:
    """Top answer ``answers[item][t]`` (right iff it is the truth), with pinned draws."""
    ids = np.array(answers, dtype=np.int64)
    full = np.full(ids.shape, 50.0)
    draw = np.array(draws, dtype=np.float64)
    features = TimestepFeatures(full, full, full, full, full * 0, full * 0, ids, ids, draw=draw)
    right = ids == np.array(truth)[:, None]
    return ModuleFeatures(features, right, right, Vocabulary(), truth=np.array(truth))


# ------------------------------------------------------ the thinned oracle ---

# One dish of three items, truth 0, T = 3: item 0 right at once; item 1 wrong, then
# right; item 2 wrong twice, then right. Draws per item and timestep:
#   item 0: 0.9 0.9 0.9    item 1: 0.3 0.3 0.3    item 2: 0.7 0.2 0.9
DISH = module(
    [[0, 0, 0], [1, 0, 0], [1, 1, 0]],
    [0, 0, 0],
    [[0.9, 0.9, 0.9], [0.3, 0.3, 0.3], [0.7, 0.2, 0.9]],
)


def alone(rule: QueryRule, features: ModuleFeatures) -> RunOutcome:
    (outcome,) = simulate_runs(
        np.arange(features.correct_single.shape[0])[None],
        [[Stage("m1", rule, features)]],
        DecayingWorkload(),
        "test",
        T,
        "module",
    )
    return outcome


def test_the_thinned_oracle_curve_on_a_hand_worked_dish() -> None:
    # SR is the share of timesteps that succeed (asked, or right).
    # f = 0 never asks (the baseline): item 0 right (tn); item 1 wrong (fn), right (tn);
    #   item 2 wrong, wrong (fn, fn), right (tn): 6 timesteps, 3 succeed: SR 0.5, 0 questions.
    # f = 0.5 asks at a wrong answer whose draw is below 0.5: item 0 right (tn; a right
    #   answer is never asked about); item 1 wrong, draw 0.3: asked (tp); item 2 wrong,
    #   draw 0.7: not asked (fn); wrong again, draw 0.2: asked (tp): 4 timesteps, 3
    #   succeed: SR 0.75, 2 questions.
    # f = 1 is the oracle: items 1 and 2 asked at their first attempt: SR 1, 2 questions.
    expected = {
        0.0: (Confusion(tp=0, tn=3, fp=0, fn=3), [1, 1, 2, 1, 2, 3], 0.5, 0),
        0.5: (Confusion(tp=2, tn=1, fp=0, fn=1), [1, 1, 1, 2], 0.75, 2),
        1.0: (Confusion(tp=2, tn=1, fp=0, fn=0), [1, 1, 1], 1.0, 2),
    }
    for f, (confusion, timesteps, sr, questions) in expected.items():
        outcome = alone(ThinnedOracle(f=f), DISH)
        assert outcome.confusions[0] == confusion, f
        assert outcome.tables[0].timestep.tolist() == timesteps
        assert outcome.confusions[0].success_rate == sr
        assert outcome.confusions[0].n_queries == questions
        assert not (outcome.tables[0].queried & outcome.tables[0].correct).any()
    # At f = 1 it is the oracle, decision for decision.
    oracle = alone(Oracle(), DISH)
    assert alone(ThinnedOracle(f=1.0), DISH).confusions == oracle.confusions


def test_a_sweep_of_f_in_one_call_equals_each_f_alone() -> None:
    rules = [ThinnedOracle(f=f) for f in (0.0, 0.5, 1.0)]
    outcomes = simulate_runs(
        np.arange(3)[None],
        [[Stage("m1", rule, DISH)] for rule in rules],
        DecayingWorkload(),
        "test",
        T,
        "module",
    )
    assert [o.confusions for o in outcomes] == [alone(r, DISH).confusions for r in rules]


# ----------------------------------------------------------- perfect blame ---

STRAWBERRY, BANANA = 0, 1
SKEWER, SCOOP = 0, 1
ZERO = [[0.0] * T] * 2  # every draw below f: perfect blame at f = 1 wherever it may


def bite(m1: ModuleFeatures, m2: ModuleFeatures, rule: QueryRule) -> RunOutcome:
    """Both items end to end, each module with ``rule`` (m2 told the truth is m2 again)."""
    (outcome,) = simulate_runs(
        np.arange(2)[None],
        [[Stage("m1", rule, m1), Stage("m2", rule, m2, m2)]],
        DecayingWorkload(),
        "test",
        T,
        "end_to_end",
    )
    return outcome


def asked(outcome: RunOutcome, k: int) -> list[tuple[int, int]]:
    """(item, timestep) where stage ``k`` asked."""
    table = outcome.tables[k]
    return [
        (int(i), int(t))
        for i, t, q in zip(table.instance, table.timestep, table.queried, strict=True)
        if q
    ]


# Item A: a strawberry; m1 names it right every time; m2 (told "strawberry") says scoop
# at t1 and t2 (wrong: it is skewered), skewer at t3. Item B: a strawberry m1 calls a
# banana at t1 and t2 (wrong), a strawberry at t3; m2 says skewer throughout (right).
M1 = module([[STRAWBERRY] * T, [BANANA, BANANA, STRAWBERRY]], [STRAWBERRY] * 2, ZERO)
M2 = module([[SCOOP, SCOOP, SKEWER], [SKEWER] * T], [SKEWER] * 2, ZERO)


def test_perfect_blame_asks_the_module_at_fault_last_time_not_the_other() -> None:
    outcome = bite(M1, M2, PerfectBlame(f=1.0))
    # t1 is a first attempt: nobody was at fault before, nobody asks. A fails (m2 wrong,
    # m1 right), B fails (m1 wrong, m2 right). At t2 it asks m2 about A (m2 was at fault)
    # and m1 about B (m1 was): both succeed. It never asks m1 about A, nor m2 about B.
    assert asked(outcome, 0) == [(1, 2)]
    assert asked(outcome, 1) == [(0, 2)]
    end = outcome.end_to_end
    assert (end.timesteps, end.successes, end.questions) == (4, 2, 2)
    # The oracle asks where the answer is wrong: at t1, m2 about A and m1 about B.
    oracle = bite(M1, M2, Oracle())
    assert asked(oracle, 0) == [(1, 1)] and asked(oracle, 1) == [(0, 1)]
    assert (oracle.end_to_end.timesteps, oracle.end_to_end.questions) == (2, 2)


def test_perfect_blame_thinned_by_its_draws() -> None:
    # f = 0.5 with m2's draw 0.6 at A's t2: not asked there; m2 is wrong again at t2 (at
    # fault), its draw at t3 is 0.1: asked, but m2 is right at t3 anyway (an overask).
    m2 = module([[SCOOP, SCOOP, SKEWER], [SKEWER] * T], [SKEWER] * 2, [[0.0, 0.6, 0.1], ZERO[0]])
    outcome = bite(M1, m2, PerfectBlame(f=0.5))
    assert asked(outcome, 1) == [(0, 3)]
    assert asked(outcome, 0) == [(1, 2)]


def test_perfect_blame_alone_on_a_module_asks_at_every_retry() -> None:
    # Module mode: a retry means the module's answer was wrong and acted on. On DISH it
    # asks item 1 at t2 and item 2 at t2 (f = 1), whatever the answer then: item 1 is
    # right at t2 (asked though right), item 2 wrong (asked, rescued).
    outcome = alone(PerfectBlame(f=1.0), DISH)
    assert asked(outcome, 0) == [(1, 2), (2, 2)]
    assert outcome.confusions[0] == Confusion(tp=1, tn=1, fp=1, fn=2)
    # At f = 0 it is the baseline.
    assert alone(PerfectBlame(f=0.0), DISH).confusions[0] == Confusion(tp=0, tn=3, fp=0, fn=3)


# --------------------------------------------------------- in the protocol ---


def test_both_are_references_that_pass_check_rule() -> None:
    assert {"thinned_oracle", "perfect_blame"} <= set(REFERENCE_RULES)
    for name in ("thinned_oracle", "perfect_blame"):
        assert tags_of(BUILTIN_RULES[name]).reference
        assert "one_equals_many" in check_rule(name)
    with pytest.raises(ValueError, match="f must be in"):
        ThinnedOracle(f=1.5)


def test_the_frontier_holds_both_curves_and_the_thinned_oracle_ends_at_the_oracle() -> None:
    catalog = load_catalog()
    config = ProtocolConfig(
        rules=("baseline", "oracle", "thinned_oracle", "perfect_blame"),
        epsilons=(0.1,),
        settings=SimulationSettings(3, 4),
        seed=3,
        frontier=True,
    )
    result = run_protocol(SimulatedBackend(catalog, seed=3), load_dishes(catalog), catalog, config)
    for scope in (Scope.of("m1"), Scope.of("m2"), END_TO_END):
        thinned = result.frontier[(scope, "thinned_oracle")]
        blame = result.frontier[(scope, "perfect_blame")]
        assert [f for f, _, _ in thinned] == [f for f, _, _ in blame] == list(FRACTION_GRID)
        if scope.end_to_end:
            e2e = [result.end_to_end_of(r, "test") for r in ("baseline", "oracle")]
            ends = [(0.0, e2e[0].success_rate), (float(e2e[1].questions), e2e[1].success_rate)]
        else:
            one = [result.confusion(scope.name, r, "test") for r in ("baseline", "oracle")]
            ends = [(0.0, one[0].success_rate), (float(one[1].n_queries), one[1].success_rate)]
        assert [thinned[0][1:], thinned[-1][1:]] == ends
        assert blame[0][1:] == ends[0]


@pytest.mark.parametrize("rule", ["thinned_oracle", "perfect_blame"])
def test_a_session_refuses_them(rule: str) -> None:
    with pytest.raises(BiteaskInputError, match=r"--rule-m2.*not for use with a person"):
        build_rules(SessionSettings(rule_m2=rule, epsilon_m2=None))
