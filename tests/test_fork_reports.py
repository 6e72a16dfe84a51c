"""The food-on-fork report in the offline engine (:mod:`biteask.protocol.fork_reports`), by hand.

A scripted item: m1 names the food wrong at timestep 1 (the bite fails, and
the fork may hold the wrong item), m2 picks a wrong action at timestep 2 (the
fork is empty), and both are right at timestep 3. The reports the rules see
are computed here from the streams themselves and scipy's Beta, not from the
model's code.
"""

from __future__ import annotations

import functools
from dataclasses import replace
from typing import ClassVar

import numpy as np
import pytest
from scipy import stats

from biteask.backends.simulated.backend import SimulatedBackend
from biteask.backends.simulated.profile import load_simulator_profile
from biteask.foods import FoodCatalog, load_catalog, load_dishes
from biteask.outputs import FloatArray, Vocabulary
from biteask.protocol.config import SplitKey
from biteask.protocol.decision_table import RunOutcome
from biteask.protocol.engine import Stage, simulate_runs
from biteask.protocol.fork_reports import FORK_ON_STREAM, FORK_REPORT_STREAM, ForkDraws
from biteask.protocol.run import ProtocolConfig, ProtocolResult, run_protocol
from biteask.protocol.samples import ModuleFeatures
from biteask.protocol.simulation import DETECTION_CHUNK
from biteask.robot.fork_report import ForkReportModel
from biteask.rules import Rule, TimestepFeatures, Verdicts
from biteask.rules.history import ItemHistory
from biteask.rules.reference import module_draws
from biteask.workload import DecayingWorkload

T = 3
SEED = 11


def module(answers: list[int], truth: int) -> ModuleFeatures:
    """One item whose top answer at timestep t is ``answers[t]``; right iff it is ``truth``."""
    ids = np.array([answers], dtype=np.int64)
    full = np.full(ids.shape, 50.0)
    features = TimestepFeatures(full, full, full, full, full * 0, full * 0, ids, ids)
    right = ids == truth
    return ModuleFeatures(features, right, right, Vocabulary(), truth=np.array([truth]))


class Spy(Rule):
    """Never asks; keeps the (attempt, fork_report) of every decision it makes."""

    name = "fork_spy"
    title = "FORK SPY"
    colour = "black"
    seen: ClassVar[list[tuple[int, float | None]]] = []

    def decide_many(self, features: TimestepFeatures, workload: FloatArray) -> Verdicts:
        assert features.attempt is not None
        reports = features.fork_report
        for i, attempt in enumerate(features.attempt):
            self.seen.append((int(attempt), None if reports is None else float(reports[i])))
        return Verdicts(np.zeros(workload.shape, dtype=bool), self.common(workload))


def scripted(fork: ForkDraws | None) -> tuple[RunOutcome, list[tuple[int, float | None]]]:
    """The scripted item end to end (m1 wrong at t1, m2 wrong at t2), and what Spy saw."""
    m1 = module([2, 1, 1], truth=1)
    m2 = module([0, 5, 0], truth=0)
    stages = [Stage("m1", Spy(), m1), Stage("m2", Spy(), m2, m2)]
    Spy.seen = []
    (outcome,) = simulate_runs(
        np.array([[0]]), [stages], DecayingWorkload(), "test", T, "end_to_end", True, False,
        None, fork,
    )  # fmt: skip
    return outcome, list(Spy.seen)


@pytest.mark.parametrize("wrong_item_on_fork", [1.0, 0.0])
def test_a_failed_bites_report_follows_from_the_streams(wrong_item_on_fork: float) -> None:
    model = ForkReportModel(accuracy=0.8, concentration=6.0, wrong_item_on_fork=wrong_item_on_fork)
    draws = ForkDraws.keyed(model, SEED, ["tiny"], ["tiny/0"], T)
    # The two streams, by name: the same (seed, stream, dish, item) hash slips use.
    u_on = module_draws(SEED, "<fork-on>", ["tiny"], ["tiny/0"], T)[0]
    u_report = module_draws(SEED, "<fork-report>", ["tiny"], ["tiny/0"], T)[0]
    assert (FORK_ON_STREAM, FORK_REPORT_STREAM) == ("<fork-on>", "<fork-report>")
    assert draws.on[0].tolist() == u_on.tolist() and draws.report[0].tolist() == u_report.tolist()
    # κ·a = 4.8, κ·(1 − a) = 1.2: Beta(4.8, 1.2) with food on the fork, Beta(1.2, 4.8) without.
    # t1: m1 acted on a wrong label: food on the fork iff u_on < wrong_item_on_fork.
    held = bool(u_on[0] < wrong_item_on_fork)
    assert held is (wrong_item_on_fork == 1.0)
    after_t1 = stats.beta.ppf(u_report[0], *((4.8, 1.2) if held else (1.2, 4.8)))
    # t2: m1 right, m2 wrong: the fork is empty whatever u_on says.
    after_t2 = stats.beta.ppf(u_report[1], 1.2, 4.8)
    outcome, seen = scripted(draws)
    e = outcome.end_to_end
    assert (e.timesteps, e.successes) == (3, 1)  # lands at t3
    # m1 then m2 decide at each timestep; both see the report after the last failure.
    reports = [np.nan if r is None else r for _, r in seen]
    assert None not in [r for _, r in seen]
    assert [a for a, _ in seen] == [1, 1, 2, 2, 3, 3]
    assert np.isnan(reports[0]) and np.isnan(reports[1])  # a first attempt: no report yet
    assert reports[2:4] == pytest.approx([after_t1, after_t1])
    assert reports[4:6] == pytest.approx([after_t2, after_t2])
    # The decision tables keep, per row, the report after the row's timestep (NaN: landed).
    for table in outcome.tables:
        assert table.timestep.tolist() == [1, 2, 3]
        assert table.fork_report is not None
        assert table.fork_report[:2] == pytest.approx([after_t1, after_t2])
        assert np.isnan(table.fork_report[2])


def test_without_a_report_table_the_feature_is_none_and_nothing_changes() -> None:
    plain, seen = scripted(None)
    assert [r for _, r in seen] == [None] * 6
    assert all(table.fork_report is None for table in plain.tables)
    drawn, _ = scripted(ForkDraws.keyed(ForkReportModel(), SEED, ["tiny"], ["tiny/0"], T))
    # Reports change no count: a rule that does not read them decides the same.
    assert plain.end_to_end == drawn.end_to_end
    assert [t.queried.tolist() for t in plain.tables] == [t.queried.tolist() for t in drawn.tables]


def test_one_items_history_holds_its_report() -> None:
    assert ItemHistory().fork_report is None
    assert ItemHistory(2, 1, fork_report=0.9).arrays().fork_report is not None
    assert np.isnan(ItemHistory(fork_report=float("nan")).arrays().fork_report).all()  # type: ignore[arg-type]
    with pytest.raises(ValueError, match="fork_report"):
        ItemHistory(2, 1, fork_report=1.5)


# ------------------------------------------------------------ the protocol ---


class ForkListener(Rule):
    """Asks where the robot reported food on the fork after a failure (> 0.75, the web app's)."""

    name = "fork_listener"
    title = "FORK LISTENER"
    colour = "tab:brown"

    def decide_many(self, features: TimestepFeatures, workload: FloatArray) -> Verdicts:
        report = features.fork_report
        asks = np.zeros(workload.shape, dtype=bool) if report is None else report > 0.75
        return Verdicts(asks, self.common(workload))


@functools.cache
def catalog() -> FoodCatalog:
    return load_catalog()


def protocol(report: bool, keep_tables: bool, chunk_items: int | None = None) -> ProtocolResult:
    cat = catalog()
    profile = load_simulator_profile(cat, "paper-slips")
    assert profile.execution is not None and profile.execution.report == ForkReportModel()
    if not report:
        profile = replace(profile, execution=replace(profile.execution, report=None))
    config = ProtocolConfig(
        seed=3,
        rules=("baseline", ForkListener),
        chunk_items=DETECTION_CHUNK if chunk_items is None else chunk_items,
    )
    backend = SimulatedBackend(cat, profile, seed=3)
    return run_protocol(backend, load_dishes(cat), cat, config, keep_tables=keep_tables)


def test_metrics_only_equals_tables_with_a_report_and_a_rule_that_reads_it() -> None:
    # In one chunk, and in chunks of at most 5 items (a chunk draws its own samples,
    # so each lean run is held to the run with tables of the same chunks).
    for chunk_items in (None, 5):
        full, lean = protocol(True, True, chunk_items), protocol(True, False, chunk_items)
        assert lean.end_to_end == full.end_to_end
        assert lean.results == full.results
    full = protocol(True, True)
    # The listener heard the reports: it asked at some retries, end to end only.
    without = protocol(False, True)
    key: tuple[str, SplitKey] = ("fork_listener", "test")
    assert full.end_to_end[key].n_queries > 0
    assert without.end_to_end[key].n_queries == 0
    assert without.end_to_end[key] == without.end_to_end[("baseline", "test")]
    # The modules alone never see a report (nothing is carried out): unchanged.
    assert full.results == without.results


def test_no_report_table_keeps_the_slips_profiles_outcomes() -> None:
    # A rule that reads no report decides as before: baseline's numbers are the same.
    with_report, without = protocol(True, True), protocol(False, True)
    assert with_report.end_to_end[("baseline", "test")] == without.end_to_end[("baseline", "test")]
