"""The metrics-only protocol run: one chunk of dishes at a time (``keep_tables=False``).

:func:`metrics_only` carries out a :class:`~biteask.protocol.runner.ProtocolRun`
keeping no decision tables. What such a run keeps of
the calibration datasets, and how it parks features, is in
:mod:`biteask.protocol.chunks`.
"""

from __future__ import annotations

from biteask.metrics import Confusion, EndToEndOutcome, FirstStep
from biteask.protocol.chunks import (
    NO_DECISIONS,
    NO_OUTCOME,
    Spill,
    SplitView,
    add_confusions,
    add_outcomes,
)
from biteask.protocol.config import ProtocolResult, Tally, split_key
from biteask.protocol.frontier import (
    add_end_to_end_frontier,
    add_module_frontier,
    beside,
    end_to_end_frontier_runs,
    frontier_points,
    module_frontier_runs,
)
from biteask.protocol.holdout import (
    NO_FIRST,
    add_firsts,
    keep_firsts,
    keep_sweep_firsts,
    run_holdout,
    stage_firsts,
)
from biteask.protocol.operating import run_operating
from biteask.protocol.runner import ProtocolRun
from biteask.protocol.simulation import RunOutcome, SplitFeatures, iter_dish_chunks
from biteask.spec import END_TO_END, Mode, Scope, Split

CALIBRATION, TEST = Split.CALIBRATION, Split.TEST


def metrics_only(
    run: ProtocolRun, calibration_dishes: SplitView, test_dishes: SplitView, spill: Spill
) -> ProtocolResult:
    """``run``'s metrics, one chunk of dishes at a time; no decision table is kept."""
    return _Pass(run).carry_out(calibration_dishes, test_dishes, spill)


class _Pass:
    """One metrics-only pass over a run: the first steps it has added up so far.

    ``firsts`` holds them per scope and split, chunk by chunk: each module's on
    the calibration split (the sweep runs, in sweep order), and end to end's
    on each split (in rule order). Keyed by :class:`Scope`, so that a module
    name never meets a split's.
    """

    def __init__(self, run: ProtocolRun) -> None:
        self.run = run
        self.firsts: dict[tuple[Scope, Split], list[FirstStep]] = {}

    def carry_out(
        self, calibration_dishes: SplitView, test_dishes: SplitView, spill: Spill
    ) -> ProtocolResult:
        """Metrics only, one chunk of dishes at a time."""
        tally = Tally()
        swept, kept = self.lean_sweep(calibration_dishes, spill)
        for module in self.run.modules:
            self.run.choose(module, swept[module.name], tally)
            firsts = self.firsts[(Scope.of(module), CALIBRATION)]
            keep_sweep_firsts(tally, self.run.config, module, firsts)
        together = self.lean_test(test_dishes, tally)
        if self.run.config.end_to_end:
            together[CALIBRATION] = self.lean_end_to_end_calibration(kept, spill, tally.best)
            # The rules' rows, then the --rule pipeline's (if any).
            names = (*self.run.config.rules, *self.run.config.pipeline_names)
            for k, name in enumerate(names):
                for split in Split:
                    tally.end_to_end[(name, split_key(split))] = together[split][k]
                self.run.tick(f"end to end {name}", 1)
            for split in Split:
                firsts = self.firsts[(END_TO_END, split)]
                keep_firsts(tally, END_TO_END, self.run.config.rules, split, firsts)
        if self.run.config.holdout:
            run_holdout(self.run, calibration_dishes, tally)
        tally.operating = run_operating(self.run, calibration_dishes, test_dishes)
        tally.n_items = {
            split_key(CALIBRATION): calibration_dishes.n_items(),
            split_key(TEST): test_dishes.n_items(),
        }
        return self.run.result(tally)

    def lean_sweep(
        self, calibration_dishes: SplitView, spill: Spill
    ) -> tuple[dict[str, list[Confusion]], list[dict[str, SplitFeatures] | None]]:
        """Every module's sweep over the calibration chunks, and the features kept for later.

        End to end needs the calibration chunks' features again, at the best
        ε. Up to KEPT_FEATURES_ITEMS instances stay in memory (None in the
        list: that chunk is in ``spill``); the rest go to an anonymous
        temporary file, read back in order: memory stays bounded, and no
        backend is asked for a sample twice.
        """
        n_sweep = sum(len(self.run.grid(r)) for r in self.run.config.rules)
        swept = {m.name: [NO_DECISIONS] * n_sweep for m in self.run.modules}
        self.firsts = {(Scope.of(m), CALIBRATION): [NO_FIRST] * n_sweep for m in self.run.modules}
        kept: list[dict[str, SplitFeatures] | None] = []
        budget = self.run.kept_features_items // self.run.blocks
        for chunk in iter_dish_chunks(calibration_dishes, self.run.config.chunk_items):
            features = self.run.features(chunk, self.run.rng)
            size = sum(len(d.images) for d in chunk)
            if size <= budget:
                kept.append(features)
                budget -= size
            else:
                kept.append(None)
                spill.put(features)
            for module in self.run.modules:
                runs = self.run.sweep_runs(module, features)
                outcomes = self.run.simulate(features, runs, CALIBRATION, Mode.MODULE, False)
                swept[module.name] = add_confusions(
                    swept[module.name], [o.confusions[0] for o in outcomes]
                )
                self.add_firsts((Scope.of(module), CALIBRATION), stage_firsts(outcomes, 0))
        self.run.tick("samples (calibration)", 1)
        return swept, kept

    def lean_test(self, test_dishes: SplitView, tally: Tally) -> dict[Split, list[EndToEndOutcome]]:
        """Every module's test at its best ε, chunk by chunk; the end-to-end test outcomes."""
        rules = self.run.config.rules
        tested = {m.name: [NO_DECISIONS] * len(rules) for m in self.run.modules}
        together = {split: [NO_OUTCOME] * self.n_rows for split in Split}
        test_firsts = {m.name: [NO_FIRST] * len(rules) for m in self.run.modules}
        self.firsts[(END_TO_END, TEST)] = [NO_FIRST] * len(rules)
        config = self.run.config
        points = frontier_points(config) if config.frontier else []
        for chunk in iter_dish_chunks(test_dishes, config.chunk_items):
            features = self.run.features(chunk, self.run.rng)
            for module in self.run.modules:
                # The frontier's runs go beside the test runs: one pass of the engine.
                runs, at_test, at_frontier = beside(
                    rules,
                    self.run.test_runs(module, tally.best, features),
                    points,
                    module_frontier_runs(self.run, module, features) if points else [],
                )
                outcomes = self.run.simulate(features, runs, TEST, Mode.MODULE, False)
                tested_now = [outcomes[k] for k in at_test]
                tested[module.name] = add_confusions(
                    tested[module.name], [o.confusions[0] for o in tested_now]
                )
                test_firsts[module.name] = add_firsts(
                    test_firsts[module.name], stage_firsts(tested_now, 0)
                )
                if points:
                    found = [outcomes[k].confusions[0] for k in at_frontier]
                    add_module_frontier(tally, config, module.name, found)
            if config.end_to_end:
                runs, at_test, at_frontier = beside(
                    rules,
                    self.run.end_to_end_runs(tally.best, features),
                    points,
                    end_to_end_frontier_runs(self.run, features) if points else [],
                )
                outcomes = self.run.simulate(features, runs, TEST, Mode.END_TO_END, False)
                tested_now = [outcomes[k] for k in at_test]
                rows = tested_now + self.pipeline(features, tally.best, TEST)
                together[TEST] = add_outcomes(together[TEST], [o.end_to_end for o in rows])
                self.add_firsts((END_TO_END, TEST), stage_firsts(tested_now, -1))
                if points:
                    found_e2e = [outcomes[k].end_to_end for k in at_frontier]
                    add_end_to_end_frontier(tally, config, found_e2e)
        self.run.tick("samples (test)", 1)
        for module in self.run.modules:
            keep_firsts(tally, Scope.of(module), rules, TEST, test_firsts[module.name])
            for name, confusion in zip(rules, tested[module.name], strict=True):
                tally.results[(module.name, name, split_key(TEST))] = confusion
                self.run.tick(f"test {module} {name}", 1)
        return together

    def lean_end_to_end_calibration(
        self,
        kept: list[dict[str, SplitFeatures] | None],
        spill: Spill,
        best: dict[tuple[str, str], float | None],
    ) -> list[EndToEndOutcome]:
        """Every rule end to end on the calibration chunks, from kept or spilled features."""
        together = [NO_OUTCOME] * self.n_rows
        self.firsts[(END_TO_END, CALIBRATION)] = [NO_FIRST] * len(self.run.config.rules)
        for features_kept in kept:
            features = features_kept if features_kept is not None else spill.get()
            runs = self.run.end_to_end_runs(best, features)
            outcomes = self.run.simulate(features, runs, CALIBRATION, Mode.END_TO_END, False)
            rows = outcomes + self.pipeline(features, best, CALIBRATION)
            together = add_outcomes(together, [o.end_to_end for o in rows])
            self.add_firsts((END_TO_END, CALIBRATION), stage_firsts(outcomes, -1))
        return together

    @property
    def n_rows(self) -> int:
        """End-to-end rows: one per rule, and the ``--rule`` pipeline's."""
        return len(self.run.config.rules) + len(self.run.config.pipeline_names)

    def pipeline(
        self,
        features: dict[str, SplitFeatures],
        best: dict[tuple[str, str], float | None],
        split: Split,
    ) -> list[RunOutcome]:
        """The ``--rule`` pipeline's outcome on one chunk (an engine pass of its own, so that
        the rules' runs are simulated exactly as without it); [] without ``--rule``."""
        runs = self.run.pipeline_runs(best, features)
        return self.run.simulate(features, runs, split, Mode.END_TO_END, False) if runs else []

    def add_firsts(self, key: tuple[Scope, Split], parts: list[FirstStep]) -> None:
        """Add one chunk's first steps to the lean run's running totals under ``key``."""
        self.firsts[key] = add_firsts(self.firsts[key], parts)
