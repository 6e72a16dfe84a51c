"""The metrics-only protocol run: one chunk of dishes at a time (``keep_tables=False``).

:class:`LeanRun` holds the methods of a protocol run that keep no decision
tables; :class:`biteask.experiment._Run` mixes it in. What a lean run keeps of
the calibration datasets, and how it parks features, is in
:mod:`biteask.experiment_chunks`.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from biteask.experiment_beyond import (
    END_TO_END,
    NO_FIRST,
    add_firsts,
    keep_firsts,
    keep_sweep_firsts,
    run_holdout,
    stage_firsts,
)
from biteask.experiment_chunks import (
    NO_DECISIONS,
    NO_OUTCOME,
    Spill,
    SplitView,
    add_confusions,
    add_outcomes,
)
from biteask.experiment_config import (
    Progress,
    ProtocolConfig,
    ProtocolResult,
    Tally,
    split_key,
)
from biteask.experiment_frontier import add_frontier
from biteask.foods import Dish
from biteask.metrics import Confusion, EndToEndOutcome, FirstStep
from biteask.rules import Rule
from biteask.simulation import RunOutcome, SplitFeatures, Stage, iter_dish_chunks
from biteask.spec import Mode, Module, Split

#: Calibration instances whose features a lean run keeps in memory for its
#: end-to-end pass (about 1 KB each with shared samples); beyond, they are
#: spilled to a temporary file.
KEPT_FEATURES_ITEMS = 131_072
CALIBRATION, TEST = Split.CALIBRATION, Split.TEST


class LeanRun:
    """The metrics-only half of a protocol run (see :func:`~biteask.experiment.run_protocol`).

    The other half (:class:`biteask.experiment._Run`) gives the attributes
    and methods declared here.
    """

    config: ProtocolConfig
    rng: np.random.Generator
    tick: Progress
    blocks: int
    #: First steps so far: per module (sweep runs), per split (end to end).
    firsts: dict[str, list[FirstStep]]

    @property
    def kept_features_items(self) -> int:
        """How many calibration instances' features stay in memory (else spilled)."""
        return KEPT_FEATURES_ITEMS

    def grid(self, rule_name: str) -> Sequence[float | None]:
        raise NotImplementedError

    def features(
        self, dishes: Sequence[Dish], rng: np.random.Generator
    ) -> dict[str, SplitFeatures]:
        raise NotImplementedError

    def rule(self, module: Module, rule_name: str, epsilon: float | None) -> Rule:
        raise NotImplementedError

    def sweep_runs(self, module: Module, features: dict[str, SplitFeatures]) -> list[list[Stage]]:
        raise NotImplementedError

    def test_runs(
        self,
        module: Module,
        best: dict[tuple[str, str], float | None],
        features: dict[str, SplitFeatures],
    ) -> list[list[Stage]]:
        raise NotImplementedError

    def end_to_end_runs(
        self, best: dict[tuple[str, str], float | None], features: dict[str, SplitFeatures]
    ) -> list[list[Stage]]:
        raise NotImplementedError

    def simulate(
        self,
        features: dict[str, SplitFeatures],
        runs: list[list[Stage]],
        split: Split,
        mode: Mode,
        keep_tables: bool,
    ) -> list[RunOutcome]:
        raise NotImplementedError

    def choose(self, module: Module, sweep_results: list[Confusion], tally: Tally) -> None:
        raise NotImplementedError

    def result(self, tally: Tally) -> ProtocolResult:
        raise NotImplementedError

    def lean(
        self, calibration_dishes: SplitView, test_dishes: SplitView, spill: Spill
    ) -> ProtocolResult:
        """Metrics only, one chunk of dishes at a time (see :func:`run_protocol`)."""
        tally = Tally()
        swept, kept = self.lean_sweep(calibration_dishes, spill)
        for module in self.config.modules:
            self.choose(module, swept[module.name], tally)
            keep_sweep_firsts(tally, self.config, module, self.firsts[module.name])
        together = self.lean_test(test_dishes, tally)
        if self.config.end_to_end:
            together[CALIBRATION] = self.lean_end_to_end_calibration(kept, spill, tally.best)
            for k, name in enumerate(self.config.rules):
                for split in Split:
                    tally.end_to_end[(name, split_key(split))] = together[split][k]
                self.tick(f"end to end {name}", 1)
            for split in Split:
                keep_firsts(tally, END_TO_END, self.config.rules, split, self.firsts[split])
        if self.config.holdout:
            run_holdout(self, calibration_dishes, tally)
        tally.n_items = {
            split_key(CALIBRATION): calibration_dishes.n_items(),
            split_key(TEST): test_dishes.n_items(),
        }
        return self.result(tally)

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
        n_sweep = sum(len(self.grid(r)) for r in self.config.rules)
        swept = {m.name: [NO_DECISIONS] * n_sweep for m in self.config.modules}
        self.firsts = {m.name: [NO_FIRST] * n_sweep for m in self.config.modules}
        kept: list[dict[str, SplitFeatures] | None] = []
        budget = self.kept_features_items // self.blocks
        for chunk in iter_dish_chunks(calibration_dishes, self.config.chunk_items):
            features = self.features(chunk, self.rng)
            size = sum(len(d.images) for d in chunk)
            if size <= budget:
                kept.append(features)
                budget -= size
            else:
                kept.append(None)
                spill.put(features)
            for module in self.config.modules:
                runs = self.sweep_runs(module, features)
                outcomes = self.simulate(features, runs, CALIBRATION, Mode.MODULE, False)
                swept[module.name] = add_confusions(
                    swept[module.name], [o.confusions[0] for o in outcomes]
                )
                self.add_firsts(module.name, stage_firsts(outcomes, 0))
        self.tick("samples (calibration)", 1)
        return swept, kept

    def lean_test(self, test_dishes: SplitView, tally: Tally) -> dict[Split, list[EndToEndOutcome]]:
        """Every module's test at its best ε, chunk by chunk; the end-to-end test outcomes."""
        rules = self.config.rules
        tested = {m.name: [NO_DECISIONS] * len(rules) for m in self.config.modules}
        together = {split: [NO_OUTCOME] * len(rules) for split in Split}
        test_firsts = {m.name: [NO_FIRST] * len(rules) for m in self.config.modules}
        self.firsts[TEST] = [NO_FIRST] * len(rules)
        for chunk in iter_dish_chunks(test_dishes, self.config.chunk_items):
            features = self.features(chunk, self.rng)
            for module in self.config.modules:
                runs = self.test_runs(module, tally.best, features)
                outcomes = self.simulate(features, runs, TEST, Mode.MODULE, False)
                tested[module.name] = add_confusions(
                    tested[module.name], [o.confusions[0] for o in outcomes]
                )
                test_firsts[module.name] = add_firsts(
                    test_firsts[module.name], stage_firsts(outcomes, 0)
                )
            if self.config.end_to_end:
                runs = self.end_to_end_runs(tally.best, features)
                outcomes = self.simulate(features, runs, TEST, Mode.END_TO_END, False)
                together[TEST] = add_outcomes(together[TEST], [o.end_to_end for o in outcomes])
                self.add_firsts(TEST, stage_firsts(outcomes, -1))
            if self.config.frontier:
                add_frontier(self, features, tally)
        self.tick("samples (test)", 1)
        for module in self.config.modules:
            keep_firsts(tally, module.name, rules, TEST, test_firsts[module.name])
            for name, confusion in zip(rules, tested[module.name], strict=True):
                tally.results[(module.name, name, split_key(TEST))] = confusion
                self.tick(f"test {module} {name}", 1)
        return together

    def lean_end_to_end_calibration(
        self,
        kept: list[dict[str, SplitFeatures] | None],
        spill: Spill,
        best: dict[tuple[str, str], float | None],
    ) -> list[EndToEndOutcome]:
        """Every rule end to end on the calibration chunks, from kept or spilled features."""
        together = [NO_OUTCOME] * len(self.config.rules)
        self.firsts[CALIBRATION] = [NO_FIRST] * len(self.config.rules)
        for features_kept in kept:
            features = features_kept if features_kept is not None else spill.get()
            runs = self.end_to_end_runs(best, features)
            outcomes = self.simulate(features, runs, CALIBRATION, Mode.END_TO_END, False)
            together = add_outcomes(together, [o.end_to_end for o in outcomes])
            self.add_firsts(CALIBRATION, stage_firsts(outcomes, -1))
        return together

    def add_firsts(self, key: str, parts: list[FirstStep]) -> None:
        """Add one chunk's first steps to the lean run's running totals under ``key``."""
        self.firsts[key] = add_firsts(self.firsts[key], parts)
