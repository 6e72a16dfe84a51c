"""The offline simulation of Section IV-A: properties of decision tables, determinism, shape.

Semantics checked (DESIGN.md): a query always succeeds; not asking and being right
is a success; not asking and being wrong reruns the module on the same item at
the next timestep, up to T timesteps, after which the item fails.
"""

from __future__ import annotations

import functools
import os
import subprocess
import sys
from collections import defaultdict

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from biteask.backends.base import action_vocabulary, label_vocabulary
from biteask.backends.simulated.backend import SimulatedBackend
from biteask.calibration import ConfidenceIntervals
from biteask.foods import Dish, FoodCatalog, load_catalog, load_dishes, split_dishes, virtual_images
from biteask.metrics import Confusion
from biteask.protocol.run import DEFAULT_SEED, ProtocolConfig, ProtocolResult, run_protocol
from biteask.protocol.simulation import (
    DECISION_COLUMNS,
    DecisionTable,
    ModuleFeatures,
    SimulationSettings,
    SplitSamples,
    collect_split_samples,
    simulate_end_to_end,
    simulate_module,
)
from biteask.rules import QueryRule, make_rule, rule_takes_epsilon
from biteask.workload import DecayingWorkload, PastQuery

PAPER = {
    "m1": ConfidenceIntervals(93.62, 12.51, 5.82, 11.66),
    "m2": ConfidenceIntervals(93.64, 13.72, 5.24, 11.20),
}
QUERY_TYPE = {"m1": "label", "m2": "action"}


@functools.cache
def catalog() -> FoodCatalog:
    return load_catalog()


@functools.cache
def builtin_dishes() -> tuple[Dish, ...]:
    return load_dishes(catalog())


@functools.cache
def backend(seed: int, difficulty: float) -> SimulatedBackend:
    return SimulatedBackend(catalog(), seed=seed, difficulty_scale=difficulty)


def samples_for(
    dishes: tuple[Dish, ...], seed: int, difficulty: float, sim: SimulationSettings
) -> SplitSamples:
    cat = catalog()
    return collect_split_samples(
        backend(seed, difficulty),
        dishes,
        cat,
        sim,
        np.random.default_rng(seed),
        label_vocabulary(cat),
        action_vocabulary(cat),
    )


def rule_named(name: str, module: str, epsilon: float = 0.4) -> QueryRule:
    return make_rule(name, epsilon, PAPER[module])


def run(
    samples: SplitSamples, rule: QueryRule, module: str, sim: SimulationSettings
) -> DecisionTable:
    features = ModuleFeatures.from_samples(getattr(samples, module))
    return simulate_module(
        samples.layout, features, rule, DecayingWorkload(), module, "test", sim.max_timesteps
    )


def items_of(table: DecisionTable) -> dict[tuple[int, int], list[int]]:
    """Row indices per (dish, position), in table order."""
    rows: dict[tuple[int, int], list[int]] = defaultdict(list)
    for r in range(len(table)):
        rows[(int(table.dish[r]), int(table.position[r]))].append(r)
    return rows


def check_table(table: DecisionTable, layout: np.ndarray, max_timesteps: int) -> None:
    """Every semantic property a decision table of one module must have."""
    rows = items_of(table)
    expected_items = {(int(d), int(p)) for d, p in zip(*np.nonzero(layout >= 0), strict=True)}
    assert set(rows) == expected_items, "every item is attempted, and only items"
    for (d, p), idx in rows.items():
        # At most T timesteps, numbered 1, 2, …, in order.
        assert 1 <= len(idx) <= max_timesteps
        assert table.timestep[idx].tolist() == list(range(1, len(idx) + 1))
        assert set(table.instance[idx].tolist()) == {int(layout[d, p])}
        ends = table.queried[idx] | table.correct[idx]
        # A query never fails and a silent correct answer succeeds: either ends the item,
        # so no row follows such a row.
        assert not ends[:-1].any()
        if not ends[-1]:
            # Never queried nor correct: the item used all T timesteps and failed.
            assert len(idx) == max_timesteps
            assert not table.queried[idx].any() and not table.correct[idx].any()
    # Rows are ordered dish, position, timestep.
    keys = list(
        zip(table.dish.tolist(), table.position.tolist(), table.timestep.tolist(), strict=True)
    )
    assert keys == sorted(keys)
    assert np.all((table.workload >= 0) & (table.workload <= 1))


def check_quantities(table: DecisionTable, module: str, epsilon: float) -> None:
    """The logged quantities explain every decision (a log is self-explaining)."""
    q = table.quantities
    assert np.array_equal(q["w"], table.workload)
    w = table.workload
    if table.rule in ("rule_1a", "rule_1b"):
        c = q["c_star" if table.rule == "rule_1a" else "c_bar_star"]
        ci = PAPER[module]
        atypical = np.array([(not ci.in_top(x)) or ci.in_second(x) for x in c], dtype=bool)
        assert np.array_equal(table.queried, atypical & (w < epsilon))
        assert np.all(q["epsilon"] == epsilon)
    elif table.rule == "rule_2":
        assert np.array_equal(table.queried, q["G"] > np.round(w * epsilon, 12))
        assert np.all(q["epsilon"] == epsilon)
        assert np.all((q["G"] >= -1 - 1e-9) & (q["G"] <= 2 + 1e-9))
    elif table.rule == "baseline":
        assert not table.queried.any()
    elif table.rule == "always":
        assert table.queried.all()


def check_workload(table: DecisionTable, module: str) -> None:
    """The w of each row is DecayingWorkload().predict on that dish's earlier queries."""
    model = DecayingWorkload()
    history: dict[int, list[PastQuery]] = defaultdict(list)
    for r in range(len(table)):
        d, clock = int(table.dish[r]), int(table.clock[r])
        expected = model.predict(QUERY_TYPE[module], clock, history[d])
        assert table.workload[r] == pytest.approx(expected, abs=1e-9)
        if table.queried[r]:
            history[d].append(PastQuery(QUERY_TYPE[module], clock))


# ---------------------------------------------------- built-in dishes ---

RULES = ("baseline", "always", "rule_1a", "rule_1b", "rule_2")


@pytest.mark.parametrize("seed", [0, DEFAULT_SEED, 42])
@pytest.mark.parametrize("difficulty", [0.0, 1.0, 3.0])
def test_builtin_dishes_tables_are_well_formed(seed: int, difficulty: float) -> None:
    sim = SimulationSettings()
    for split in ("calibration", "test"):
        dishes = split_dishes(builtin_dishes(), split)
        samples = samples_for(dishes, seed, difficulty, sim)
        n_items = int((samples.layout >= 0).sum())
        assert n_items == (14 if split == "calibration" else 16)
        for module in ("m1", "m2"):
            for name in RULES:
                for eps in (0.05, 0.4, 1.0):
                    table = run(samples, rule_named(name, module, eps), module, sim)
                    check_table(table, samples.layout, sim.max_timesteps)
                    check_workload(table, module)
                    check_quantities(table, module, eps)
                    truth = getattr(samples, module).truth[table.instance]
                    assert np.array_equal(table.correct, table.answer == truth)
                    if name in ("baseline", "always"):
                        break


@pytest.mark.parametrize("module", ["m1", "m2"])
@pytest.mark.parametrize("difficulty", [1.0, 6.0])
def test_always_query_succeeds_on_every_item_with_one_question(
    module: str, difficulty: float
) -> None:
    sim = SimulationSettings()
    samples = samples_for(split_dishes(builtin_dishes(), "test"), 3, difficulty, sim)
    table = run(samples, make_rule("always", None, None), module, sim)
    c = Confusion.from_arrays(table.queried, table.correct)
    assert c.success_rate == 1.0
    assert c.n_queries == 16 == len(table)
    assert c.fn == 0 and c.tn == 0


@pytest.mark.parametrize("module", ["m1", "m2"])
def test_one_timestep_gives_one_row_per_item(module: str) -> None:
    sim = SimulationSettings(max_timesteps=1, n_batch=10)
    samples = samples_for(split_dishes(builtin_dishes(), "test"), 5, 3.0, sim)
    for name in RULES:
        table = run(samples, rule_named(name, module), module, sim)
        assert len(table) == 16
        assert table.timestep.tolist() == [1] * 16
        check_table(table, samples.layout, 1)


def test_baseline_hard_model_uses_all_timesteps_on_failures() -> None:
    # A very hard model fails a lot; the baseline never asks, so each failing item
    # shows exactly T = 5 FN rows.
    sim = SimulationSettings()
    samples = samples_for(split_dishes(builtin_dishes(), "test"), 1, 8.0, sim)
    table = run(samples, make_rule("baseline", None, None), "m1", sim)
    rows = items_of(table)
    failed = [idx for idx in rows.values() if not table.correct[idx[-1]]]
    assert failed, "the hard model should fail some item"
    assert all(len(idx) == 5 for idx in failed)
    c = Confusion.from_arrays(table.queried, table.correct)
    assert c.tp == c.fp == 0
    assert c.tn == len(rows) - len(failed)
    # Every row but the last of a successful item is an FN, as is every row of a failed one.
    assert c.fn == len(table) - c.tn
    assert sum(len(idx) for idx in failed) == 5 * len(failed)


def test_simulation_settings_validation() -> None:
    with pytest.raises(ValueError):
        SimulationSettings(max_timesteps=0)
    with pytest.raises(ValueError):
        SimulationSettings(n_batch=0)
    assert SimulationSettings().n_trials == 50


# ------------------------------------------------- random small dishes ---

LABELS = load_catalog().labels


@st.composite
def dish_sets(draw: st.DrawFn) -> tuple[Dish, ...]:
    n_dishes = draw(st.integers(1, 3))
    dishes = []
    for d in range(n_dishes):
        labels = draw(st.lists(st.sampled_from(LABELS), min_size=1, max_size=4, unique=True))
        items = [catalog().item(label) for label in labels]
        dishes.append(Dish(f"dish{d}", "test", "", virtual_images(f"dish{d}", "test", items)))
    return tuple(dishes)


@settings(max_examples=30, deadline=None)
@given(
    dishes=dish_sets(),
    seed=st.integers(0, 50),
    difficulty=st.sampled_from([0.0, 1.0, 3.0, 8.0]),
    max_timesteps=st.integers(1, 5),
    n_batch=st.integers(1, 4),
    name=st.sampled_from(RULES),
    module=st.sampled_from(["m1", "m2"]),
    epsilon=st.sampled_from([0.05, 0.3, 0.45, 1.0]),
)
def test_random_dishes_tables_are_well_formed(
    dishes: tuple[Dish, ...],
    seed: int,
    difficulty: float,
    max_timesteps: int,
    n_batch: int,
    name: str,
    module: str,
    epsilon: float,
) -> None:
    sim = SimulationSettings(max_timesteps=max_timesteps, n_batch=n_batch)
    samples = samples_for(dishes, seed, difficulty, sim)
    n_items = sum(len(d.images) for d in dishes)
    table = run(samples, rule_named(name, module, epsilon), module, sim)
    check_table(table, samples.layout, max_timesteps)
    check_workload(table, module)
    check_quantities(table, module, epsilon)
    truth = getattr(samples, module).truth[table.instance]
    assert np.array_equal(table.correct, table.answer == truth)
    c = Confusion.from_arrays(table.queried, table.correct)
    if name == "always":
        assert c.success_rate == 1.0 and c.n_queries == n_items == len(table)
    if name == "baseline":
        assert c.n_queries == 0
    if max_timesteps == 1:
        assert len(table) == n_items


@settings(max_examples=20, deadline=None)
@given(
    dishes=dish_sets(),
    seed=st.integers(0, 50),
    difficulty=st.sampled_from([1.0, 4.0]),
    max_timesteps=st.integers(1, 5),
    name=st.sampled_from(RULES),
)
def test_end_to_end_tables_pair_up_and_end_items(
    dishes: tuple[Dish, ...], seed: int, difficulty: float, max_timesteps: int, name: str
) -> None:
    sim = SimulationSettings(max_timesteps=max_timesteps, n_batch=3)
    samples = samples_for(dishes, seed, difficulty, sim)
    rules = {m: rule_named(name, m) for m in ("m1", "m2")}
    t1, t2 = simulate_end_to_end(samples, rules, DecayingWorkload(), "test", max_timesteps)
    assert len(t1) == len(t2)
    for col in ("dish", "position", "instance", "timestep", "clock"):
        assert np.array_equal(getattr(t1, col), getattr(t2, col))
    ok = (t1.queried | t1.correct) & (t2.queried | t2.correct)
    assert np.array_equal(t1.correct, t1.answer == samples.m1.truth[t1.instance])
    assert np.array_equal(t2.correct, t2.answer == samples.m2.truth[t2.instance])
    # Both modules' questions share the dish's workload session, m1 first.
    model = DecayingWorkload()
    history: dict[int, list[PastQuery]] = defaultdict(list)
    for r in range(len(t1)):
        d, clock = int(t1.dish[r]), int(t1.clock[r])
        assert t1.workload[r] == pytest.approx(model.predict("label", clock, history[d]))
        if t1.queried[r]:
            history[d].append(PastQuery("label", clock))
        assert t2.workload[r] == pytest.approx(model.predict("action", clock, history[d]))
        if t2.queried[r]:
            history[d].append(PastQuery("action", clock))
    for idx in items_of(t1).values():
        assert 1 <= len(idx) <= max_timesteps
        assert not ok[idx[:-1]].any()
        if not ok[idx[-1]]:
            assert len(idx) == max_timesteps


# ------------------------------------------------------------ protocol ---


@functools.cache
def protocol(seed: int) -> ProtocolResult:
    return run_protocol(
        SimulatedBackend(catalog(), seed=seed),
        builtin_dishes(),
        catalog(),
        ProtocolConfig(seed=seed),
    )


def _fresh_protocol(seed: int) -> ProtocolResult:
    return run_protocol(
        SimulatedBackend(catalog(), seed=seed),
        builtin_dishes(),
        catalog(),
        ProtocolConfig(seed=seed),
    )


COLUMNS = DECISION_COLUMNS


def _tables_equal(a: DecisionTable, b: DecisionTable) -> bool:
    if (a.module, a.rule, a.epsilon, a.split, a.mode) != (
        b.module,
        b.rule,
        b.epsilon,
        b.split,
        b.mode,
    ):
        return False
    if not all(np.array_equal(getattr(a, c), getattr(b, c)) for c in COLUMNS):
        return False
    if set(a.quantities) != set(b.quantities):
        return False
    return all(
        np.array_equal(a.quantities[k], b.quantities[k], equal_nan=True) for k in a.quantities
    )


def test_protocol_is_deterministic() -> None:
    first, second = protocol(DEFAULT_SEED), _fresh_protocol(DEFAULT_SEED)
    assert first.results == second.results
    assert first.best_epsilon == second.best_epsilon
    assert first.end_to_end == second.end_to_end
    for module in ("m1", "m2"):
        assert first.calibration.intervals(module) == second.calibration.intervals(module)
    assert first.calibration.m1_entries == second.calibration.m1_entries
    assert first.calibration.m2_entries == second.calibration.m2_entries
    assert len(first.tables) == len(second.tables) > 0
    for a, b in zip(first.tables, second.tables, strict=True):
        assert _tables_equal(a, b)


def test_protocol_seed_changes_something() -> None:
    first, other = protocol(DEFAULT_SEED), protocol(DEFAULT_SEED + 1)
    assert first.calibration.m1 != other.calibration.m1 or any(
        not _tables_equal(a, b) for a, b in zip(first.tables, other.tables, strict=True)
    )
    # The samples themselves differ.
    assert not np.array_equal(
        first.samples["test"].m1.outputs.confidences,
        other.samples["test"].m1.outputs.confidences,
        equal_nan=True,
    )


def test_protocol_tables_are_well_formed() -> None:
    result = protocol(DEFAULT_SEED)
    module_tables = [t for t in result.tables if t.mode == "module"]
    # Per module: every ε of the grid per swept rule (1 run for the baseline) on the
    # calibration dishes, plus one test run per rule. The paper's: 2 × (1 + 3 × 10) + 2 × 4.
    config = result.config
    per_module = sum(
        (len(config.epsilons) if rule_takes_epsilon(r) else 1) + 1 for r in config.rules
    )
    assert len(module_tables) == 2 * per_module
    if config.rules == ("baseline", "rule_1a", "rule_1b", "rule_2"):
        assert len(module_tables) == 2 * (1 + 3 * 10) + 2 * 4
    for table in module_tables:
        layout = result.samples["calibration" if table.split == "calibration" else "test"].layout
        check_table(table, layout, 5)
    for (module, rule, split), confusion in result.results.items():
        matching = [
            t
            for t in module_tables
            if (t.module, t.rule, t.split) == (module, rule, split)
            and t.epsilon == result.best_epsilon[(module, rule)]
        ]
        assert any(Confusion.from_arrays(t.queried, t.correct) == confusion for t in matching)


def test_paper_shape_baseline_fails_on_the_test_dishes() -> None:
    result = protocol(DEFAULT_SEED)
    calibration = result.results[("m1", "baseline", "calibration")]
    test = result.results[("m1", "baseline", "test")]
    assert test.success_rate <= calibration.success_rate - 0.3
    assert test.n_queries == calibration.n_queries == 0


@pytest.mark.parametrize("module", ["m1", "m2"])
def test_simulator_calibration_statistics_are_well_formed(module: str) -> None:
    # Closeness to the paper (±2 points) is a property of the mean over seeds,
    # not of one seed — a 24-entry σ moves by ~2–3 points from seed to seed;
    # tests/test_simulator_profile.py checks it over 200 seeds.
    ci = protocol(DEFAULT_SEED).calibration.intervals(module)
    assert ci.n_entries == 24
    assert 0 < ci.second_mean < ci.top_mean <= 100
    assert ci.top_std > 0 and ci.second_std > 0


_DIGEST_SCRIPT = """
import hashlib
from biteask.backends.simulated.backend import SimulatedBackend
from biteask.protocol.run import DEFAULT_SEED, ProtocolConfig, run_protocol
from biteask.foods import load_catalog, load_dishes
cat = load_catalog()
result = run_protocol(SimulatedBackend(cat, seed=DEFAULT_SEED), load_dishes(cat), cat,
                      ProtocolConfig(seed=DEFAULT_SEED))
h = hashlib.sha256()
for t in result.tables:
    for col in ("instance", "timestep", "queried", "correct", "workload", "answer"):
        h.update(getattr(t, col).tobytes())
h.update(repr(sorted(result.results.items())).encode())
print(h.hexdigest())
"""


@pytest.mark.slow
def test_protocol_is_deterministic_across_processes() -> None:
    """No per-process randomness (such as str hashing) leaks into the results."""
    digests = set()
    for hash_seed in ("1", "2"):
        env = {**os.environ, "PYTHONHASHSEED": hash_seed}
        out = subprocess.run(
            [sys.executable, "-c", _DIGEST_SCRIPT],
            env=env,
            capture_output=True,
            text=True,
            check=True,
            timeout=120,
        )
        digests.add(out.stdout.strip())
    assert len(digests) == 1
