"""The paper's protocol (Section IV): calibrate, sweep ε, pick the best, test.

1. Build the calibration datasets and confidence intervals of m1 and m2 on the
   calibration dishes (Section II-A).
2. For every rule and module, simulate the calibration dishes at every ε of
   the grid (0.05 … 0.50).
3. Pick the best ε by nMCC, then SR; remaining ties go to the **smallest**
   ε by default (``tie_break="largest"`` flips it). The paper picks
   ε = 0.05 for Rule 2 in both modules, which on a flat calibration sweep
   only a smallest-ε tie-break gives; and ties are the rule, not the
   exception (several ε share the top nMCC and SR in most sweeps).
4. Simulate the test dishes at the best ε, per module, and end to end (both
   modules at their best ε; a timestep succeeds only if every module asked
   or was right, see :class:`~biteask.metrics.EndToEndOutcome`).

Samples: by default (``samples="shared"``) the model answers of a split are
drawn once and shared by every rule and ε, so rule comparisons are paired.
``samples="per-rule"`` draws fresh answers for each rule, as the paper did
(its Table I rows differ in ways shared samples cannot produce): rule k of
``rules`` reads trial block k of ``len(rules)·T·N_batch`` trials per instance.

Randomness: one ``numpy.random.Generator`` seeded with ``seed`` draws the
substitutes of the calibration set, then those of the calibration dishes'
simulation, then those of the test dishes' (a backend draws its own answers
from the same seed). The same seed gives the same tables and logs, byte for
byte.
"""

from __future__ import annotations

from collections.abc import Iterable, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from biteask.backends.base import Backend, action_vocabulary, label_vocabulary
from biteask.calibration import CalibrationData, build_calibration
from biteask.experiment_beyond import (
    END_TO_END,
    keep_firsts,
    keep_sweep_firsts,
    run_holdout,
    stage_firsts,
)
from biteask.experiment_chunks import (
    Spill,
    SplitView,
    check_splits,
    intervals_only,
    merge_calibrations,
    module_calibration,
)
from biteask.experiment_config import (
    DEFAULT_SEED,
    EPSILON_GRID,
    SAMPLE_SHARING,
    TIE_BREAKS,
    Progress,
    ProtocolConfig,
    ProtocolResult,
    RuleSpec,
    SampleSharing,
    SplitKey,
    SweepPoint,
    Tally,
    TieBreak,
    progress_steps,
    select_best,
    split_key,
)
from biteask.experiment_frontier import add_frontier, frontier_values
from biteask.experiment_lean import KEPT_FEATURES_ITEMS, LeanRun
from biteask.foods import Dish, FoodCatalog
from biteask.metrics import Confusion, FirstStep
from biteask.rules import Rule, build_rule, tags_of
from biteask.simulation import (
    RunOutcome,
    SplitFeatures,
    SplitSamples,
    Stage,
    collect_split_samples,
    end_to_end_stages,
    iter_dish_chunks,
    pipeline_vocabularies,
    simulate_runs,
    split_features,
    split_trial_blocks,
)
from biteask.spec import Mode, Module, Split
from biteask.workload import DecayingWorkload, WorkloadModel

__all__ = [
    "DEFAULT_SEED",
    "EPSILON_GRID",
    "KEPT_FEATURES_ITEMS",
    "SAMPLE_SHARING",
    "TIE_BREAKS",
    "Progress",
    "ProtocolConfig",
    "ProtocolResult",
    "RuleSpec",
    "SampleSharing",
    "SplitKey",
    "SplitView",
    "SweepPoint",
    "TieBreak",
    "progress_steps",
    "run_protocol",
    "select_best",
]

CALIBRATION, TEST = Split.CALIBRATION, Split.TEST


def run_protocol(
    backend: Backend,
    dishes: Sequence[Dish],
    catalog: FoodCatalog,
    config: ProtocolConfig | None = None,
    workload: WorkloadModel | None = None,
    progress: Progress | None = None,
    keep_tables: bool = True,
) -> ProtocolResult:
    """Run the paper's protocol on ``dishes`` with answers from ``backend``.

    ``progress(label, steps)`` is called as work is done (for progress bars).
    Each rule is built as ``cls(epsilon=ε)`` (or ``cls()``) and fitted on the
    module's calibration data, per module and ε.

    With ``keep_tables=False`` the result holds no decision tables and no
    samples (``tables == []``, ``samples == {}``), only the metrics: that is
    what a study of many seeds or a very large run needs. The samples are then
    drawn, turned into features and simulated one chunk of dishes at a time
    (``config.chunk_items``), so memory does not grow with the number of
    items; the numbers are the same as with ``keep_tables=True``. The
    calibration features wait for the end-to-end pass (which needs the best
    ε) in memory up to :data:`KEPT_FEATURES_ITEMS` instances, beyond that in
    an anonymous temporary file; the calibration datasets are reduced to
    their intervals.
    """
    config = config or ProtocolConfig()
    run = _Run(
        backend,
        catalog,
        config,
        workload or DecayingWorkload(),
        progress or (lambda _label, _steps: None),
        np.random.default_rng(config.seed),
    )
    if keep_tables:
        calibration_dishes = tuple(SplitView(dishes, CALIBRATION))
        test_dishes = tuple(SplitView(dishes, TEST))
        check_splits(bool(calibration_dishes), bool(test_dishes))
        run.calibrate(calibration_dishes, keep_datasets=True)
        return run.keeping_tables(calibration_dishes, test_dishes)
    # Dishes are read as they are needed, never all held at once: a lazy
    # sequence of a million items stays lazy.
    calibration_view, test_view = SplitView(dishes, CALIBRATION), SplitView(dishes, TEST)
    check_splits(bool(calibration_view), bool(test_view))
    run.calibrate(calibration_view, keep_datasets=False)
    spill = Spill()
    try:
        return run.lean(calibration_view, test_view, spill)
    finally:
        spill.close()


@dataclass
class _Run(LeanRun):
    """One protocol run: its inputs, random state and calibration."""

    backend: Backend
    catalog: FoodCatalog
    config: ProtocolConfig
    workload: WorkloadModel
    tick: Progress
    rng: np.random.Generator
    calibration: CalibrationData | None = None

    def __post_init__(self) -> None:
        self.labels = label_vocabulary(self.catalog)
        self.actions = action_vocabulary(self.catalog)
        self.modules = self.config.modules
        self.vocabularies = pipeline_vocabularies(
            self.modules, self.catalog, self.labels, self.actions
        )
        self.classes: dict[str, type[Rule]] = dict(
            zip(self.config.rules, self.config.rule_classes, strict=True)
        )
        # With per-rule samples, each rule reads its own block of trials.
        self.blocks = len(self.config.rules) if self.config.samples == "per-rule" else 1
        #: A lean run's first steps so far: per module (sweep runs), per split (end to end).
        self.firsts: dict[str, list[FirstStep]] = {}

    def calibrate(self, calibration_dishes: Iterable[Dish], keep_datasets: bool) -> None:
        """Section II-A: the calibration datasets and intervals (first draws of the rng).

        The calibration dishes are asked for in the same chunks of whole dishes
        as the samples (one chunk: one request, as before chunking). Without
        ``keep_datasets`` only the intervals are kept (see :func:`intervals_only`).
        """
        parts: list[CalibrationData] = []
        for chunk in iter_dish_chunks(calibration_dishes, self.config.chunk_items):
            part = build_calibration(
                self.backend,
                [img for d in chunk for img in d.images],
                self.rng,
                self.labels,
                self.actions,
                modules=self.modules,
                vocabularies=self.vocabularies,
            )
            # Without the datasets, a chunk's part is cut down to its confidences at once.
            parts.append(part if keep_datasets else intervals_only([part]))
        self.calibration = merge_calibrations(parts) if keep_datasets else intervals_only(parts)
        self.tick("calibration", 1)

    @property
    def kept_features_items(self) -> int:
        """:data:`KEPT_FEATURES_ITEMS`, read when used (a test may patch this module's)."""
        return KEPT_FEATURES_ITEMS

    @property
    def intervals(self) -> CalibrationData:
        assert self.calibration is not None, "calibrate first"
        return self.calibration

    def grid(self, rule_name: str) -> Sequence[float | None]:
        """The ε values swept for ``rule_name`` (one None for rules without ε)."""
        return self.config.grid(rule_name)

    def rule(self, module: Module, rule_name: str, epsilon: float | None) -> Rule:
        """The rule at ``epsilon``, fitted on ``module``'s calibration data (or both modules')."""
        rule = build_rule(self.classes[rule_name], epsilon, self.config.alpha)
        if tags_of(rule).fits_bite:  # one calibration for the whole bite
            bite_rule: Any = rule
            return bite_rule.fit_bite(self.intervals, module)  # type: ignore[no-any-return]
        return rule.fit(module_calibration(self.intervals, module))

    def features(
        self, dishes: Sequence[Dish], rng: np.random.Generator
    ) -> dict[str, SplitFeatures]:
        """Features each rule reads on ``dishes`` (the raw samples are dropped)."""
        _, features = self.draw(dishes, rng)
        return features

    def draw(
        self, dishes: Sequence[Dish], rng: np.random.Generator
    ) -> tuple[SplitSamples, dict[str, SplitFeatures]]:
        """Samples of ``dishes`` (the first trial block's) and the features each rule reads."""
        drawn = collect_split_samples(
            self.backend,
            dishes,
            self.catalog,
            self.config.settings,
            rng,
            self.labels,
            self.actions,
            blocks=self.blocks,
            chunk_items=self.config.chunk_items,
            modules=self.modules,
        )
        parts = split_trial_blocks(drawn, self.blocks)
        seed = self.config.seed if self.config.needs_draws else None
        features = [split_features(part, self.config.needs_candidates, seed) for part in parts]
        per_rule = {
            name: features[k if self.blocks > 1 else 0] for k, name in enumerate(self.config.rules)
        }
        return parts[0], per_rule

    # -------------------------------------------------------------- runs ---

    def sweep_runs(self, module: Module, features: dict[str, SplitFeatures]) -> list[list[Stage]]:
        """One run per rule and ε of the grid, in rule order then ε order."""
        return [
            [
                Stage(
                    module,
                    self.rule(module, name, eps),
                    features[name].features(module.name),
                )
            ]
            for name in self.config.rules
            for eps in self.grid(name)
        ]

    def test_runs(
        self,
        module: Module,
        best: dict[tuple[str, str], float | None],
        features: dict[str, SplitFeatures],
    ) -> list[list[Stage]]:
        """One run per rule at its best ε."""
        return [
            [
                Stage(
                    module,
                    self.rule(module, name, best[(module.name, name)]),
                    features[name].features(module.name),
                )
            ]
            for name in self.config.rules
        ]

    def end_to_end_runs(
        self, best: dict[tuple[str, str], float | None], features: dict[str, SplitFeatures]
    ) -> list[list[Stage]]:
        """One run per rule: every module at its best ε."""
        return [
            end_to_end_stages(
                features[name],
                {m.name: self.rule(m, name, best[(m.name, name)]) for m in self.modules},
            )
            for name in self.config.rules
        ]

    def simulate(
        self,
        features: dict[str, SplitFeatures],
        runs: list[list[Stage]],
        split: Split,
        mode: Mode,
        keep_tables: bool,
    ) -> list[RunOutcome]:
        layout = next(iter(features.values())).layout
        return simulate_runs(
            layout,
            runs,
            self.workload,
            split,
            self.config.settings.max_timesteps,
            mode,
            keep_tables,
            self.config.memory,
        )

    def choose(self, module: Module, sweep_results: list[Confusion], tally: Tally) -> None:
        """Each rule's sweep points (in run order), its best ε and its calibration result."""
        results = iter(sweep_results)
        for name in self.config.rules:
            points = [SweepPoint(eps, next(results)) for eps in self.grid(name)]
            chosen = select_best(points, self.config.tie_break)
            self.tick(f"sweep {module} {name}", len(points))
            tally.sweep[(module.name, name)] = points
            tally.best[(module.name, name)] = chosen.epsilon
            tally.results[(module.name, name, split_key(CALIBRATION))] = chosen.confusion

    def result(self, tally: Tally) -> ProtocolResult:
        return ProtocolResult(
            backend_name=self.backend.name,
            backend_model=self.backend.model,
            simulated=self.backend.simulated,
            config=self.config,
            calibration=self.intervals,
            samples=tally.samples,
            sweep=tally.sweep,
            best_epsilon=tally.best,
            results=tally.results,
            end_to_end=tally.end_to_end,
            tables=tally.tables,
            n_items=tally.n_items,
            first_step=tally.first_step,
            frontier=frontier_values(tally.frontier, tally.frontier_end_to_end),
        )

    # ------------------------------------------------- keeping every table ---

    def keeping_tables(
        self, calibration_dishes: Sequence[Dish], test_dishes: Sequence[Dish]
    ) -> ProtocolResult:
        """Every split's samples and every decision table are kept (reports, logs)."""
        tally = Tally()
        features: dict[Split, dict[str, SplitFeatures]] = {}
        for split, group in ((CALIBRATION, calibration_dishes), (TEST, test_dishes)):
            tally.samples[split_key(split)], features[split] = self.draw(group, self.rng)
            self.tick(f"samples ({split})", 1)
        for module in self.modules:
            self.module_with_tables(module, features, tally)
        if self.config.end_to_end:
            self.end_to_end_with_tables(features, tally)
        if self.config.frontier:
            add_frontier(self, features[TEST], tally)
        tally.n_items = {split: len(s.instances) for split, s in tally.samples.items()}
        if self.config.holdout:
            run_holdout(self, calibration_dishes, tally)
        return self.result(tally)

    def module_with_tables(
        self, module: Module, features: dict[Split, dict[str, SplitFeatures]], tally: Tally
    ) -> None:
        """One module's sweep, choice and test, every decision table kept."""
        cal, test = features[CALIBRATION], features[TEST]
        swept = self.simulate(cal, self.sweep_runs(module, cal), CALIBRATION, Mode.MODULE, True)
        self.choose(module, [o.confusions[0] for o in swept], tally)
        keep_sweep_firsts(tally, self.config, module, stage_firsts(swept, 0))
        tested = self.simulate(
            test, self.test_runs(module, tally.best, test), TEST, Mode.MODULE, True
        )
        keep_firsts(tally, module.name, self.config.rules, TEST, stage_firsts(tested, 0))
        swept_tables = iter(o.tables[0] for o in swept)
        for name, outcome in zip(self.config.rules, tested, strict=True):
            # Table order as the report and log expect: a rule's sweep, then its test.
            tally.tables.extend(next(swept_tables) for _ in self.grid(name))
            tally.tables.append(outcome.tables[0])
            tally.results[(module.name, name, split_key(TEST))] = outcome.confusions[0]
            self.tick(f"test {module} {name}", 1)

    def end_to_end_with_tables(
        self, features: dict[Split, dict[str, SplitFeatures]], tally: Tally
    ) -> None:
        """Every rule end to end on both splits, every decision table kept."""
        by_split = {
            split: self.simulate(
                features[split],
                self.end_to_end_runs(tally.best, features[split]),
                split,
                Mode.END_TO_END,
                True,
            )
            for split in Split
        }
        for k, name in enumerate(self.config.rules):
            for split in Split:
                outcome = by_split[split][k]
                tally.tables.extend(outcome.tables)
                tally.end_to_end[(name, split_key(split))] = outcome.end_to_end
                tally.first_step[(END_TO_END, name, split_key(split))] = outcome.first_step[-1]
            self.tick(f"end to end {name}", 1)
