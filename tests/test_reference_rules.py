"""The reference rules (random, oracle), the frontier and the comparison with random.

Hand-worked: the oracle on a scripted dish asks exactly at the wrong
timesteps; random's seeded draws (pinned values, rate ≈ p); the frontier's
shape, order and ends on a real protocol run; the paired comparison with
random on two hand-made seeds; the trade-off plot where a percentile interval
does not hold the mean (it crashed before).
"""

from __future__ import annotations

import functools
import json
from pathlib import Path

import numpy as np
import pytest

from biteask.backends.base import action_vocabulary, label_vocabulary
from biteask.backends.simulated.backend import SimulatedBackend
from biteask.calibration import ConfidenceIntervals
from biteask.errors import BiteaskInputError
from biteask.foods import load_catalog, load_dishes
from biteask.live.session_data import SessionSettings
from biteask.live.session_setup import build_rules
from biteask.metrics import Confusion, EndToEndOutcome
from biteask.outputs import Vocabulary
from biteask.protocol.blocks import Block
from biteask.protocol.run import ProtocolConfig, ProtocolResult, run_protocol
from biteask.protocol.samples import ModuleFeatures
from biteask.protocol.simulation import (
    SimulationSettings,
    Stage,
    collect_split_samples,
    simulate_runs,
    split_features,
)
from biteask.rules import ItemHistory, NeverQuery, Oracle, Random, TimestepFeatures, check_rule
from biteask.rules.reference import RANDOM_GRID, decision_draws, item_key
from biteask.spec import END_TO_END, Scope
from biteask.study import SeedMetrics, StudyInfo, StudySpec, aggregate, study_json, study_markdown
from biteask.study.executors import ProcessExecutor, SerialExecutor
from biteask.study.frontier import random_sr_at, versus_random_section
from biteask.workload import DecayingWorkload

# ----------------------------------------------------------- the oracle ---

#: One dish of three items, T = 3: item 0 right at once; item 1 wrong, then
#: right; item 2 wrong twice, then right. The confidences say nothing.
CORRECT = np.array([[True, True, True], [False, True, True], [False, False, True]])


def scripted() -> ModuleFeatures:
    n, t = CORRECT.shape
    full = np.full((n, t), 50.0)
    ids = np.zeros((n, t), dtype=np.int64)
    features = TimestepFeatures(full, full, full, full, full * 0, full * 0, ids, ids)
    return ModuleFeatures(features, CORRECT, CORRECT, Vocabulary())


def run_alone(rule: object) -> tuple[Confusion, np.ndarray, np.ndarray]:
    stage = Stage("m1", rule, scripted())  # type: ignore[arg-type]
    (outcome,) = simulate_runs(
        np.array([[0, 1, 2]]), [[stage]], DecayingWorkload(), "test", 3, "module"
    )
    table = outcome.tables[0]
    return outcome.confusions[0], table.timestep, table.queried


def test_the_oracle_asks_exactly_at_the_wrong_timesteps() -> None:
    confusion, timesteps, queried = run_alone(Oracle())
    # Items 1 and 2 are wrong at their first attempt: asked there, and done.
    assert queried.tolist() == [False, True, True]
    assert timesteps.tolist() == [1, 1, 1]
    assert confusion == Confusion(tp=2, tn=1, fp=0, fn=0)
    assert confusion.success_rate == 1.0 and confusion.n_queries == 2
    # The baseline on the same dish, item after item: item 1 fails once, item 2 twice.
    baseline, steps, _ = run_alone(NeverQuery())
    assert baseline == Confusion(tp=0, tn=3, fp=0, fn=3) and steps.tolist() == [1, 1, 2, 1, 2, 3]


@functools.cache
def protocol(keep_tables: bool = False) -> ProtocolResult:
    catalog = load_catalog()
    config = ProtocolConfig(
        rules=("baseline", "rule_2", "random", "oracle"),
        epsilons=(0.1, 0.3, 0.5),
        settings=SimulationSettings(3, 4),
        seed=3,
        frontier=True,
    )
    return run_protocol(
        SimulatedBackend(catalog, seed=3),
        load_dishes(catalog),
        catalog,
        config,
        keep_tables=keep_tables,
    )


def test_the_oracle_in_the_protocol_asks_at_every_wrong_first_attempt_and_succeeds() -> None:
    result = protocol()
    for module in ("m1", "m2"):
        oracle = result.confusion(module, "oracle", "test")
        wrong_first = result.first_step[(Scope.of(module), "baseline", "test")].confusion.fn
        assert oracle.success_rate == 1.0
        assert oracle.n_queries == wrong_first == oracle.tp and oracle.fp == 0
    assert result.end_to_end_of("oracle", "test").success_rate == 1.0


def test_check_rule_passes_both_references() -> None:
    assert "one_equals_many" in check_rule("random")
    assert "one_equals_many" in check_rule("oracle")


@pytest.mark.parametrize("rule", ["random", "oracle"])
def test_a_session_refuses_a_reference(rule: str) -> None:
    with pytest.raises(BiteaskInputError, match=r"--rule-m2.*not for use with a person"):
        build_rules(SessionSettings(rule_m2=rule, epsilon_m2=None))


# ----------------------------------------------------------- random -------


def flat(n: int, draw: np.ndarray | None = None) -> TimestepFeatures:
    zeros, ids = np.zeros(n), np.zeros(n, dtype=np.int64)
    return TimestepFeatures(zeros, zeros, zeros, zeros, zeros, zeros, ids, ids, draw=draw)


def test_draws_are_a_stable_hash_and_random_asks_at_rate_p() -> None:
    # The same key in every process and on every machine (blake2b, little-endian).
    assert item_key(0, "m1", "dish", "img#a") == 13824023450324072699
    assert item_key(0, "m1", "dish", "img#a") != item_key(1, "m1", "dish", "img#a")
    keys = np.array([item_key(7, "m1", "d", f"i{k}") for k in range(2000)], dtype=np.uint64)
    draws = decision_draws(keys, 5)
    assert draws.shape == (2000, 5) and ((draws >= 0) & (draws < 1)).all()
    asked = int((draws < 0.1).sum())
    assert asked == 995  # seeded: the exact count of 10 000 decisions below p = 0.1
    assert abs(asked / draws.size - 0.1) < 3 * np.sqrt(0.1 * 0.9 / draws.size)
    rule = Random(p=0.1)
    features = flat(4, draw=np.array([0.0, 0.09, 0.1, 0.5]))
    assert rule.decide_many(features, np.zeros(4)).queried.tolist() == [True, True, False, False]
    with pytest.raises(ValueError, match="not for use with a person"):
        rule.decide_many(flat(1), np.zeros(1))
    with pytest.raises(ValueError, match=r"\[0, 1\)"):
        ItemHistory(draw=1.0)


def test_a_sweep_of_p_decides_in_one_call_and_equals_each_p_alone() -> None:
    """Random's p sweep is one block of the engine (tag knob_elementwise), bit for bit as alone."""
    catalog = load_catalog()
    calibration = [d for d in load_dishes(catalog) if d.split == "calibration"]
    drawn = collect_split_samples(
        SimulatedBackend(catalog, seed=4),
        calibration,
        catalog,
        SimulationSettings(),
        np.random.default_rng(4),
        label_vocabulary(catalog),
        action_vocabulary(catalog),
    )
    features = split_features(drawn, draw_seed=4)
    runs = [[Stage("m1", Random(p=p), features.features("m1"))] for p in RANDOM_GRID]
    assert len(Block.group([run[0] for run in runs])) == 1
    together = simulate_runs(features.layout, runs, DecayingWorkload(), "test", 5, "module")
    asked = []
    for run, outcome in zip(runs, together, strict=True):
        (alone,) = simulate_runs(features.layout, [run], DecayingWorkload(), "test", 5, "module")
        assert outcome.confusions == alone.confusions
        a, b = outcome.tables[0], alone.tables[0]
        assert np.array_equal(a.queried, b.queried) and np.array_equal(a.timestep, b.timestep)
        for key, values in a.quantities.items():
            assert np.array_equal(values, b.quantities[key], equal_nan=True), key
        asked.append(outcome.confusions[0].n_queries)
    # p = 0 never asks, p = 1 asks at every item's first attempt.
    assert asked[0] == 0 and asked[-1] == features.layout.size - int((features.layout < 0).sum())


def test_the_frontier_has_every_knob_value_in_grid_order_and_its_ends() -> None:
    result = protocol()
    n_test = result.n_items["test"]
    for scope in (Scope.of("m1"), Scope.of("m2"), END_TO_END):
        random = result.frontier[(scope, "random")]
        assert [p for p, _, _ in random] == list(RANDOM_GRID)
        assert [p for p, _, _ in result.frontier[(scope, "rule_2")]] == [0.1, 0.3, 0.5]
        assert (scope, "baseline") not in result.frontier  # no knob, no frontier
        # p = 0 is the baseline; p = 1 asks at every first attempt (SR 1).
        if scope.end_to_end:
            baseline = result.end_to_end_of("baseline", "test").success_rate
            assert random[-1][1:] == (2 * n_test, 1.0)
        else:
            baseline = result.confusion(scope.name, "baseline", "test").success_rate
            assert random[-1][1:] == (n_test, 1.0)
        assert random[0][1:] == (0.0, baseline)
        # Module by module, a larger p asks at a superset of the first attempts.
        questions = [q for _, q, _ in random]
        if not scope.end_to_end:
            assert questions == sorted(questions)
    # The frontier's point at the chosen ε is the test result.
    best = result.best("m1", "rule_2")
    (point,) = [p for p in result.frontier[(Scope.of("m1"), "rule_2")] if p[0] == best]
    chosen = result.confusion("m1", "rule_2", "test")
    assert point[1:] == (chosen.n_queries, chosen.success_rate)


def test_the_frontier_is_the_same_keeping_tables_or_not() -> None:
    assert protocol(keep_tables=True).frontier == protocol(keep_tables=False).frontier


@pytest.mark.slow
def test_one_and_two_workers_write_the_same_study() -> None:
    spec = StudySpec(
        config=ProtocolConfig(
            rules=("baseline", "rule_2", "random", "oracle"),
            epsilons=(0.1, 0.5),
            settings=SimulationSettings(3, 4),
        )
    )
    seeds = (0, 1, 2)
    one = SerialExecutor().run(spec, seeds, lambda _n: None)
    two = ProcessExecutor(2).run(spec, seeds, lambda _n: None)
    info = StudyInfo(spec, seeds)
    text = study_json(aggregate(info, one))
    assert text == study_json(aggregate(info, two))
    document = json.loads(text)
    assert set(document["frontier"]) == {"knobs", "m1", "m2", "end_to_end"}
    assert document["frontier"]["knobs"] == {"rule_2": "epsilon", "random": "p"}
    point = document["frontier"]["m1"]["random"][0]
    assert point["knob"] == 0.0 and {"mean", "ci_low", "ci_high"} <= set(point["sr"])
    assert document["versus_random"]["m1"]["baseline"]["sr_difference"]["mean"] == 0.0
    # At 0 questions random is p = 0, the baseline itself: the same SR on every seed.
    assert document["versus_random"]["m1"]["baseline"]["verdict"] == "no difference"
    text = study_markdown(document)
    assert "## Against random asking at the rule's own questions" in text
    assert "| m1 | ORACLE |" in text and "| m1 | RANDOM |" not in text


# ------------------------------------------------------ versus random -----


def seed_metrics(
    seed: int, rule: Confusion, curve: tuple[tuple[float, float, float], ...]
) -> SeedMetrics:
    return SeedMetrics(
        seed=seed,
        confusions={("m1", "rule_2", "test"): rule, ("m2", "rule_2", "test"): rule},
        best_epsilon={},
        end_to_end={("rule_2", "test"): EndToEndOutcome(rule, 0, rule.n_queries)},
        intervals={"m1": ConfidenceIntervals(0, 0, 0, 0)},
        n_items={},
        backend_name="simulated",
        backend_model="",
        simulated=True,
        frontier={(s, "random"): curve for s in (Scope.of("m1"), Scope.of("m2"), END_TO_END)},
    )


def test_a_rule_is_compared_with_random_at_its_own_questions_seed_by_seed() -> None:
    curve = ((0.0, 0.0, 0.5), (0.5, 4.0, 0.7), (1.0, 8.0, 1.0))
    # Seed 0: 2 questions, SR 3/5 = 0.6; random there: halfway 0.5 → 0.7, 0.6. Difference 0.
    # Seed 1: 4 questions, SR 9/10 = 0.9; random at 4: 0.7. Difference +0.2.
    per_seed = [
        seed_metrics(0, Confusion(tp=2, tn=1, fp=0, fn=2), curve),
        seed_metrics(1, Confusion(tp=4, tn=5, fp=0, fn=1), curve),
    ]
    config = ProtocolConfig(rules=("rule_2", "random"), end_to_end=False)
    from biteask.study import summarize

    section = versus_random_section(config, per_seed, summarize)
    cell = section["m1"]["rule_2"]
    assert cell["random_sr"]["min"] == pytest.approx(0.6) and cell["random_sr"]["max"] == 0.7
    assert cell["sr_difference"]["mean"] == pytest.approx(0.1)
    assert cell["sr_difference"]["frac_positive"] == 0.5
    assert cell["verdict"] == "no difference"  # two seeds: the CI of the mean spans 0
    assert random_sr_at(curve, 100.0) == 1.0  # beyond the curve: its last point
    # Equal questions at two p: their SRs are averaged.
    assert random_sr_at(((0.0, 0.0, 0.4), (0.1, 0.0, 0.6), (1.0, 2.0, 1.0)), 1.0) == 0.75


# --------------------------------------------------------------- plots ----


def test_the_tradeoff_plot_draws_a_percentile_interval_that_misses_the_mean(
    tmp_path: Path,
) -> None:
    pytest.importorskip("matplotlib")
    from biteask.study import summarize
    from biteask.study.plots import plot_tradeoff

    # 49 seeds at SR 1 and one at 0: mean 0.98, 2.5th percentile 1.0 (above the mean).
    sr = summarize([1.0] * 49 + [0.0])
    assert float(sr["ci_low"] or 0) > float(sr["mean"] or 0)
    cell = {"test": {"questions": summarize([3.0] * 50), "SR": sr}}
    document = {
        "settings": {"rules": ["rule_2"]},
        "modules": {"m1": {"rule_2": cell}, "m2": {"rule_2": cell}},
        "end_to_end": {},
        "kind": "seeds",
        "simulated": True,
        "backend": "simulated",
        "seeds": {"count": 50},
    }
    path = plot_tradeoff(document, tmp_path / "tradeoff.png")
    assert path.stat().st_size > 0
