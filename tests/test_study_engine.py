"""The batched simulation engine and the lean protocol path that studies run on.

* runs simulated together (an ε sweep in one pass, where runs of one rule
  that differ only in ε decide in one call) give the same decision tables,
  bit for bit, as each run alone;
* ``run_protocol(keep_tables=False)`` gives the same metrics as the default
  path, in one chunk or many, with calibration features kept in memory or spilled to a file;
* dish chunks hold whole dishes.

No number of today's simulator is pinned: every check compares two ways of
computing the same thing.
"""

from __future__ import annotations

import functools
from typing import Any

import numpy as np
import pytest

import biteask.protocol.run as experiment
from biteask.backends.base import action_vocabulary, label_vocabulary
from biteask.backends.simulated.backend import SimulatedBackend
from biteask.calibration import ConfidenceIntervals
from biteask.foods import Dish, FoodCatalog, load_catalog, load_dishes, split_dishes
from biteask.metrics import EndToEndOutcome
from biteask.protocol.run import ProtocolConfig, ProtocolResult, run_protocol
from biteask.protocol.simulation import (
    DECISION_COLUMNS,
    DecisionTable,
    SimulationSettings,
    SplitSamples,
    Stage,
    chunk_dishes,
    collect_split_samples,
    end_to_end_stages,
    simulate_runs,
    simulate_stages,
)
from biteask.rules import make_rule
from biteask.workload import DecayingWorkload

INTERVALS = ConfidenceIntervals(93.62, 12.51, 5.82, 11.66)


@functools.cache
def catalog() -> FoodCatalog:
    return load_catalog()


@functools.cache
def dishes() -> tuple[Dish, ...]:
    return load_dishes(catalog())


@functools.cache
def samples(seed: int) -> SplitSamples:
    cat = catalog()
    return collect_split_samples(
        SimulatedBackend(cat, seed=seed),
        split_dishes(dishes(), "calibration"),
        cat,
        SimulationSettings(),
        np.random.default_rng(seed),
        label_vocabulary(cat),
        action_vocabulary(cat),
    )


def assert_tables_equal(a: DecisionTable, b: DecisionTable) -> None:
    assert (a.module, a.rule, a.epsilon, a.split, a.mode) == (
        b.module,
        b.rule,
        b.epsilon,
        b.split,
        b.mode,
    )
    for column in DECISION_COLUMNS:
        x, y = getattr(a, column), getattr(b, column)
        assert x.dtype == y.dtype and np.array_equal(x, y), column
    assert list(a.quantities) == list(b.quantities)
    for key, values in a.quantities.items():
        assert np.array_equal(values, b.quantities[key], equal_nan=True), key


@pytest.mark.parametrize("seed", [0, 5])
@pytest.mark.parametrize("module", ["m1", "m2"])
def test_runs_together_equal_runs_alone(seed: int, module: str) -> None:
    features = samples(seed).simulation_features()
    runs = [
        [Stage(module, make_rule(name, eps, INTERVALS), features.features(module))]
        for name in ("baseline", "rule_1a", "rule_1b", "rule_2", "always")
        for eps in ((None,) if name in ("baseline", "always") else (0.05, 0.3, 0.35, 1.0))
    ]
    together = simulate_runs(features.layout, runs, DecayingWorkload(), "calibration", 5, "module")
    for run, outcome in zip(runs, together, strict=True):
        (alone,) = simulate_stages(
            features.layout, run, DecayingWorkload(), "calibration", 5, "module"
        )
        assert_tables_equal(outcome.tables[0], alone)
        assert outcome.confusions[0] == alone.confusion()


def test_end_to_end_runs_together_equal_runs_alone() -> None:
    features = samples(3).simulation_features()
    runs = [
        end_to_end_stages(features, {m: make_rule(name, eps, INTERVALS) for m in ("m1", "m2")})
        for name, eps in (("baseline", None), ("rule_1a", 0.4), ("rule_1a", 0.5), ("rule_2", 0.3))
    ]
    together = simulate_runs(features.layout, runs, DecayingWorkload(), "test", 5, "end_to_end")
    lean = simulate_runs(
        features.layout, runs, DecayingWorkload(), "test", 5, "end_to_end", keep_tables=False
    )
    for run, outcome, counted in zip(runs, together, lean, strict=True):
        alone = simulate_stages(features.layout, run, DecayingWorkload(), "test", 5, "end_to_end")
        for a, b in zip(outcome.tables, alone, strict=True):
            assert_tables_equal(a, b)
        # The reference: EndToEndOutcome counted from the two tables' rows.
        reference = EndToEndOutcome.from_arrays(
            [t.queried for t in alone], [t.correct for t in alone]
        )
        assert reference == outcome.end_to_end == counted.end_to_end
        assert counted.tables == () and counted.confusions == outcome.confusions


def test_runs_must_share_their_modules() -> None:
    features = samples(0).simulation_features()
    rule = make_rule("baseline", None, None)
    with pytest.raises(ValueError, match="same modules"):
        simulate_runs(
            features.layout,
            [[Stage("m1", rule, features.m1)], [Stage("m2", rule, features.m2)]],
            DecayingWorkload(),
            "test",
            5,
            "module",
        )


def _protocol(seed: int, keep_tables: bool, **config: object) -> ProtocolResult:
    cat = catalog()
    return run_protocol(
        SimulatedBackend(cat, seed=seed),
        dishes(),
        cat,
        ProtocolConfig(seed=seed, **config),  # type: ignore[arg-type]
        keep_tables=keep_tables,
    )


def _same_metrics(a: ProtocolResult, b: ProtocolResult) -> None:
    assert a.results == b.results
    assert a.best_epsilon == b.best_epsilon
    assert a.end_to_end == b.end_to_end
    assert a.sweep == b.sweep
    assert a.n_items == b.n_items
    for module in ("m1", "m2"):
        assert a.calibration.intervals(module) == b.calibration.intervals(module)


@pytest.mark.parametrize(
    "config",
    [
        {},
        {"samples": "per-rule"},
        {"tie_break": "largest", "rules": ("rule_2", "baseline", "always")},
        {"end_to_end": False, "settings": SimulationSettings(3, 4)},
    ],
)
def test_lean_protocol_gives_the_default_metrics(config: dict[str, object]) -> None:
    full, lean = _protocol(7, True, **config), _protocol(7, False, **config)
    _same_metrics(full, lean)
    assert lean.tables == [] and lean.samples == {}
    # Without tables the calibration datasets are not kept either, only their intervals.
    assert lean.calibration.m1_entries == ()
    assert full.n_items == {
        split: sum(len(d.images) for d in split_dishes(dishes(), split))
        for split in ("calibration", "test")
    }


@pytest.mark.parametrize("kept", [10**6, 7])
def test_lean_protocol_in_many_chunks(kept: int, monkeypatch: pytest.MonkeyPatch) -> None:
    # Chunks of at most 5 items: every dish a chunk of its own. With a tiny
    # budget most calibration chunks wait in a temporary file for the end-to-end pass.
    monkeypatch.setattr(experiment, "KEPT_FEATURES_ITEMS", kept)
    for config in ({}, {"samples": "per-rule"}):
        full = _protocol(2, True, chunk_items=5, **config)
        _same_metrics(full, _protocol(2, False, chunk_items=5, **config))
        # The calibration set of many chunks holds every entry of the one-chunk set.
        whole = _protocol(2, True, **config)
        for module in ("m1", "m2"):
            assert (
                full.calibration.intervals(module).n_entries
                == whole.calibration.intervals(module).n_entries
            )
        assert [e.instance_id for e in full.calibration.m1_entries] == [
            e.instance_id for e in whole.calibration.m1_entries
        ]


def test_chunks_hold_whole_dishes() -> None:
    all_dishes = dishes()
    for size in (1, 5, 9, 10**6):
        chunks = chunk_dishes(all_dishes, size)
        assert tuple(d for chunk in chunks for d in chunk) == all_dishes
        for chunk in chunks:
            assert len(chunk) == 1 or sum(len(d.images) for d in chunk) <= size
    with pytest.raises(ValueError, match="chunk_items"):
        chunk_dishes(all_dishes, 0)
    with pytest.raises(ValueError, match="chunk_items"):
        ProtocolConfig(chunk_items=0)


def test_with_values_is_replace_and_refuses_an_unknown_feature() -> None:
    from dataclasses import replace

    from biteask.rules import TimestepFeatures

    ones, ids = np.ones(3), np.arange(3)
    features = TimestepFeatures(ones, ones, ones, ones, ones, ones, ids, ids)
    failures = np.array([0, 1, 2])
    fast = features.with_values(failures=failures)
    slow = replace(features, failures=failures)
    assert features.failures is None and type(fast) is TimestepFeatures
    for a, b in ((fast, slow), (fast.take(np.array([2, 0])), slow.take(np.array([2, 0])))):
        assert list(vars(a)) == list(vars(b))
        for name, value in vars(a).items():
            other = getattr(b, name)
            assert (value is None and other is None) or np.array_equal(value, other), name
    with pytest.raises(TypeError, match="no field 'c_truth'"):
        features.with_values(c_truth=ones)


def test_beside_puts_each_rules_frontier_after_its_run_and_says_where() -> None:
    from biteask.protocol.frontier import beside

    # Strings stand for the stages: beside() only moves runs about.
    runs: Any = [["b"], ["r1"], ["r2"]]
    extra: Any = [["r1@0.1"], ["r1@0.2"], ["r2@0.3"]]
    points = [("rule_1a", 0.1), ("rule_1a", 0.2), ("rule_2", 0.3)]
    together: Any
    together, at_runs, at_extra = beside(["baseline", "rule_1a", "rule_2"], runs, points, extra)
    assert together == [["b"], ["r1"], ["r1@0.1"], ["r1@0.2"], ["r2"], ["r2@0.3"]]
    assert [together[k] for k in at_runs] == runs
    assert [together[k] for k in at_extra] == extra
