"""Slips in the offline engine: a right bite fumbled, retried as a wrong one; worked by hand.

With an execution table a timestep where every module asked or was right may
still fail (:mod:`biteask.protocol.slips`): the item comes back at the next
timestep, its questions count as they were asked, and the decision tables
mark the timestep ``slipped``. Without a table nothing changes (the
byte-identical check of ``scripts/byte_identical.sh`` holds the bytes).
"""

from __future__ import annotations

import functools
import json
from dataclasses import fields
from pathlib import Path

import numpy as np
import pytest

from biteask.backends.base import action_vocabulary, label_vocabulary
from biteask.backends.simulated.backend import SimulatedBackend
from biteask.backends.simulated.profile import load_simulator_profile
from biteask.calibration import ConfidenceIntervals
from biteask.foods import Dish, FoodCatalog, load_catalog, load_dishes, virtual_images
from biteask.io.decision_log import group_end_to_end, read_decision_log, run_line, write_tables
from biteask.protocol.config import split_key
from biteask.protocol.engine import simulate_runs
from biteask.protocol.run import ProtocolConfig, ProtocolResult, run_protocol
from biteask.protocol.samples import ModuleFeatures, SimulationSettings, SplitSamples
from biteask.protocol.simulation import collect_split_samples, end_to_end_stages
from biteask.report import tables_markdown
from biteask.report.from_log import from_decision_log, run_record
from biteask.report.results import SLIPS_CLAUSE, from_protocol
from biteask.rules import TimestepFeatures, make_rule
from biteask.rules.history import HistoryArrays, ItemHistory
from biteask.workload import DecayingWorkload

CI = ConfidenceIntervals(93.6, 12.5, 5.8, 11.7)
T = 3


@functools.cache
def catalog() -> FoodCatalog:
    return load_catalog()


def tiny_samples() -> SplitSamples:
    """One test dish of two items (strawberry: skewer, oatmeal: scoop), every answer right.

    difficulty 0 puts every latent far above the boundary, so the simulator
    names both foods and both actions right at every trial (asserted below).
    """
    cat = catalog()
    items = [cat.item("strawberry", "skewer"), cat.item("oatmeal", "scoop")]
    dish = Dish("tiny", "test", "two items", virtual_images("tiny", "test", items))
    return collect_split_samples(
        SimulatedBackend(cat, seed=0, difficulty_scale=0.0),
        (dish,),
        cat,
        SimulationSettings(max_timesteps=T, n_batch=1),
        np.random.default_rng(0),
        label_vocabulary(cat),
        action_vocabulary(cat),
    )


def test_a_slipped_bite_is_retried_and_counted_by_hand() -> None:
    samples = tiny_samples()
    features = samples.simulation_features()
    assert features.m1.correct_single.all() and features.m2.correct_single.all()
    assert samples.layout.tolist() == [[0, 1]]
    # Where a right bite would slip, per instance (item) and timestep 1..3: the
    # strawberry slips at its first timestep only; the oatmeal at all three.
    slips = np.array([[True, False, False], [True, True, True]])
    runs = [
        end_to_end_stages(features, {m: make_rule(name, 0.4, CI) for m in ("m1", "m2")})
        for name in ("baseline", "always")
    ]
    baseline, always = simulate_runs(
        samples.layout, runs, DecayingWorkload(), "test", T, "end_to_end", True, False, slips
    )
    # baseline never asks; both modules are right at every timestep, so
    #   strawberry: t1 right but slipped (fails, retried), t2 right and lands: 2 timesteps;
    #   oatmeal:    t1, t2, t3 right but slipped: fails after T = 3 timesteps.
    # timesteps 2 + 3 = 5, successes 1 (strawberry at t2), SR 1/5, questions 0.
    # The confusion judges the modules, not the arm: 5 silent and all right, TN 5.
    e = baseline.end_to_end
    assert (e.timesteps, e.successes, e.questions, e.n_queries) == (5, 1, 0, 0)
    assert e.success_rate == 0.2
    assert (e.confusion.tn, e.confusion.fp, e.confusion.tp, e.confusion.fn) == (5, 0, 0, 0)
    m1, m2 = baseline.tables
    assert m1.timestep.tolist() == [1, 2, 1, 2, 3]
    assert m1.instance.tolist() == [0, 0, 1, 1, 1]
    # The dish's clock runs through the slipped timesteps (one workload session).
    assert m1.clock.tolist() == [0, 1, 2, 3, 4]
    assert m1.slipped is not None and m1.slipped.tolist() == [True, False, True, True, True]
    assert m2.slipped is not None and m2.slipped.tolist() == m1.slipped.tolist()
    # always asks both modules at every timestep: the same 5 timesteps, each with
    # 2 questions (10 in all, 5 timesteps asked), still 1 success — asking does not
    # keep the arm from fumbling. All asked and all right: FP 5.
    e = always.end_to_end
    assert (e.timesteps, e.successes, e.questions, e.n_queries) == (5, 1, 10, 5)
    assert e.confusion.fp == 5
    # Without slips both items land at t1: 2 timesteps, 2 successes, no mark.
    plain = simulate_runs(samples.layout, runs[:1], DecayingWorkload(), "test", T, "end_to_end")
    assert (plain[0].end_to_end.timesteps, plain[0].end_to_end.successes) == (2, 2)
    assert plain[0].tables[0].slipped is None


def test_no_feature_a_rule_reads_holds_the_slip() -> None:
    # What rules read (TimestepFeatures, HistoryArrays, ItemHistory) and the engine's
    # per-module features: a slip is seen only as a failed attempt, never by its cause.
    for kind in (TimestepFeatures, HistoryArrays, ItemHistory, ModuleFeatures):
        names = [f.name for f in fields(kind)]
        assert not [n for n in names if "slip" in n or "execution" in n], kind


# ------------------------------------------------------------ the protocol ---


@functools.cache
def protocol(profile: str) -> ProtocolResult:
    cat = catalog()
    backend = SimulatedBackend(cat, load_simulator_profile(cat, profile), seed=0)
    return run_protocol(backend, load_dishes(cat), cat, ProtocolConfig(seed=0))


def test_slips_enter_end_to_end_only_and_cost_successes() -> None:
    paper, slips = protocol("paper"), protocol("paper-slips")
    # The modules alone (Tables I and II) are judged on their answers: unchanged.
    assert slips.results == paper.results
    assert all(t.slipped is None for t in paper.tables)
    assert all((t.slipped is None) == (t.mode == "module") for t in slips.tables)
    assert any(t.slipped is not None and t.slipped.any() for t in slips.tables)
    for key, outcome in paper.end_to_end.items():
        # Fumbles cost successes and add retries; the same seed gives the same slips.
        assert slips.end_to_end[key].timesteps >= outcome.timesteps
    assert sum(o.successes for o in slips.end_to_end.values()) < sum(
        o.successes for o in paper.end_to_end.values()
    )
    again = SimulatedBackend(catalog(), load_simulator_profile(catalog(), "paper-slips"), seed=0)
    rerun = run_protocol(again, load_dishes(catalog()), catalog(), ProtocolConfig(seed=0))
    assert rerun.end_to_end == slips.end_to_end


def test_the_log_marks_slips_and_rebuilds_the_end_to_end_outcome(tmp_path: Path) -> None:
    result = protocol("paper-slips")
    path = tmp_path / "decisions.jsonl"
    with path.open("w", encoding="utf-8") as handle:
        write_tables(
            handle,
            [(t, result.samples[split_key(t.split)]) for t in result.tables],
            "simulated",
            "m",
            True,
        )
    lines = [json.loads(line) for line in path.read_text("utf-8").splitlines()]
    assert all(("slipped" in line) == (line["mode"] == "end_to_end") for line in lines)
    assert any(line.get("slipped") for line in lines)
    rebuilt = group_end_to_end(read_decision_log(path))
    assert set(rebuilt) == set(result.end_to_end)
    for key, outcome in result.end_to_end.items():
        assert rebuilt[key] == outcome


def test_a_metrics_only_run_slips_where_a_run_with_tables_does(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    # A study runs metrics only, a chunk of dishes at a time, and spills the calibration
    # features to a file beyond a budget: the slips are the same draws (they are keyed by
    # seed, dish, item and timestep, not by lane). The chunk size changes the model's
    # answers themselves (with or without slips), so both runs take the same.
    import biteask.protocol.run as run_module

    monkeypatch.setattr(run_module, "KEPT_FEATURES_ITEMS", 1)  # every chunk spilled
    cat = catalog()
    backend = SimulatedBackend(cat, load_simulator_profile(cat, "paper-slips"), seed=0)
    config = ProtocolConfig(seed=0, chunk_items=7)
    full = run_protocol(backend, load_dishes(cat), cat, config)
    lean = run_protocol(backend, load_dishes(cat), cat, config, keep_tables=False)
    assert any(t.slipped is not None and t.slipped.any() for t in full.tables)
    assert lean.end_to_end == full.end_to_end
    assert lean.results == full.results


def test_the_report_says_a_bite_may_slip_only_when_one_could(tmp_path: Path) -> None:
    slips, paper = protocol("paper-slips"), protocol("paper")
    assert SLIPS_CLAUSE in tables_markdown(slips)
    assert SLIPS_CLAUSE not in tables_markdown(paper)  # old reports keep their bytes
    # Rebuilt from its decision log (what `biteask report` reads), the report says it too.
    path = tmp_path / "decisions.jsonl"
    rows = from_protocol(slips)
    with path.open("w", encoding="utf-8") as handle:
        handle.write(run_line(run_record(rows)))
        tables = [(t, slips.samples[split_key(t.split)]) for t in slips.tables]
        write_tables(handle, tables, rows.run.backend, rows.run.model, True)
    rebuilt = from_decision_log(path)
    assert rebuilt.slips and tables_markdown(rebuilt) == tables_markdown(rows)
