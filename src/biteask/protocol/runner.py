"""One protocol run (:class:`ProtocolRun`): calibration, the rules, the samples, the engine.

A run holds its inputs (backend, catalog, config, workload model), its random
state and its calibration, and gives every step of the protocol as a method:
the calibration (Section II-A), a rule fitted at a knob value, a split's
samples and features, the runs of a sweep, a test and end to end, their
simulation, and the choice of the best knob value. How the steps are put
together is the business of its readers (:mod:`biteask.protocol.run`).
"""

from __future__ import annotations

from collections.abc import Iterable, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from biteask.backends.base import Backend, action_vocabulary, label_vocabulary
from biteask.calibration import CalibrationData
from biteask.foods import Dish, FoodCatalog
from biteask.metrics import Confusion
from biteask.protocol.calibrate import build_calibration
from biteask.protocol.chunks import intervals_only, merge_calibrations, module_calibration
from biteask.protocol.config import (
    Progress,
    ProtocolConfig,
    ProtocolResult,
    SweepPoint,
    Tally,
    select_best,
    split_key,
)
from biteask.protocol.fork_reports import with_fork_reports
from biteask.protocol.frontier import frontier_values
from biteask.protocol.simulation import (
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
from biteask.protocol.slips import with_slips
from biteask.robot.execution import execution_of
from biteask.robot.execution_trials import draw_execution_trials
from biteask.rules import QueryRule, Rule, build_rule, tags_of
from biteask.spec import Mode, Module, Split
from biteask.workload import WorkloadModel

CALIBRATION = Split.CALIBRATION


@dataclass
class ProtocolRun:
    """One protocol run: its inputs, random state and calibration, and every step it takes.

    The two ways a run is carried out read it: :func:`~biteask.protocol.with_tables.run_with_tables`
    (every decision table kept) and :func:`~biteask.protocol.metrics_only.metrics_only`
    (one chunk of dishes at a time); so do the holdout split and the frontier.
    """

    backend: Backend
    catalog: FoodCatalog
    config: ProtocolConfig
    workload: WorkloadModel
    tick: Progress
    rng: np.random.Generator
    #: Calibration instances whose features a metrics-only run keeps in memory for its
    #: end-to-end pass; beyond, they are spilled to a temporary file.
    kept_features_items: int = 131_072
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
        #: The simulator profile's execution table (None: a right bite always lands).
        self.execution = execution_of(self.backend)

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
        merged = merge_calibrations(parts) if keep_datasets else intervals_only(parts)
        # The robot's own calibration, where a right bite can slip (execution_trials).
        trials = (
            None
            if self.execution is None
            else draw_execution_trials(self.execution, self.catalog, self.config.seed)
        )
        self.calibration = merged.with_executions(trials)
        self.tick("calibration", 1)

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
        self, dishes: Sequence[Dish], rng: np.random.Generator, draws: bool = False
    ) -> dict[str, SplitFeatures]:
        """Features each rule reads on ``dishes`` (the raw samples are dropped).

        ``draws``: with the engine's seeded draws even if no rule of the
        config asks on them (a steered rule's coins).
        """
        _, features = self.draw(dishes, rng, draws)
        return features

    def draw(
        self, dishes: Sequence[Dish], rng: np.random.Generator, draws: bool = False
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
        seed = self.config.seed if self.config.needs_draws or draws else None
        features = [
            with_fork_reports(
                with_slips(
                    split_features(part, self.config.needs_candidates, seed),
                    part,
                    self.execution,
                    self.config.seed,
                ),
                part,
                self.execution,
                self.config.seed,
            )
            for part in parts
        ]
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

    def pipeline_runs(
        self, best: dict[tuple[str, str], float | None], features: dict[str, SplitFeatures]
    ) -> list[list[Stage]]:
        """The ``--rule MODULE=NAME`` pipeline (none without it): each module under its own
        rule, at the ε that rule was given for that module.

        The samples are shared (the config refuses per-rule ones), so any rule's
        features are every rule's: the first module's rule's are taken.
        """
        pairs = self.config.module_rules
        if not pairs:
            return []
        named = dict(pairs)
        rules: dict[str, QueryRule] = {
            m.name: self.rule(m, named[m.name], best[(m.name, named[m.name])]) for m in self.modules
        }
        return [end_to_end_stages(features[pairs[0][1]], rules)]

    def simulate(
        self,
        features: dict[str, SplitFeatures],
        runs: list[list[Stage]],
        split: Split,
        mode: Mode,
        keep_tables: bool,
    ) -> list[RunOutcome]:
        first = next(iter(features.values()))
        return simulate_runs(
            first.layout,
            runs,
            self.workload,
            split,
            self.config.settings.max_timesteps,
            mode,
            keep_tables,
            self.config.memory,
            # A whole bite is carried out end to end only (protocol.slips, fork_reports).
            first.slips if mode == Mode.END_TO_END else None,
            first.fork if mode == Mode.END_TO_END else None,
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
            operating=tally.operating,
        )
