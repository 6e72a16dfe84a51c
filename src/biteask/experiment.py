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

import pickle
import tempfile
from collections.abc import Callable, Iterable, Iterator, Sequence
from dataclasses import dataclass, field
from typing import IO, Literal, get_args

import numpy as np

from biteask.backends.base import Backend, action_vocabulary, label_vocabulary
from biteask.calibration import (
    CalibrationData,
    ConfidenceIntervals,
    ModuleCalibration,
    build_calibration,
)
from biteask.foods import SPLITS, Dish, FoodCatalog, Split, split_dishes
from biteask.metrics import Confusion, EndToEndOutcome
from biteask.outputs import NO_TOKEN, OutputArrays
from biteask.rules import PAPER_RULES, RULE_NAMES, QueryRule, make_rule, rule_takes_epsilon
from biteask.simulation import (
    DETECTION_CHUNK,
    MODULES,
    DecisionTable,
    RunOutcome,
    SimulationSettings,
    SplitFeatures,
    SplitSamples,
    Stage,
    collect_split_samples,
    end_to_end_stages,
    iter_dish_chunks,
    simulate_runs,
    split_trial_blocks,
)
from biteask.workload import DecayingWorkload, WorkloadModel

#: The paper's ε grid: 0.05 to 0.50 in steps of 0.05.
EPSILON_GRID: tuple[float, ...] = tuple(round(0.05 * k, 2) for k in range(1, 11))
#: The default seed of a single run. It is not chosen to fit anything: one
#: seed is an example, and `biteask study` gives the spread over many.
DEFAULT_SEED = 0

Progress = Callable[[str, int], None]
#: How ties in (nMCC, SR) between ε values are broken.
TieBreak = Literal["smallest", "largest"]
TIE_BREAKS: tuple[str, ...] = get_args(TieBreak)
#: Whether rules share one draw of model answers or each get their own.
SampleSharing = Literal["shared", "per-rule"]
SAMPLE_SHARING: tuple[str, ...] = get_args(SampleSharing)


@dataclass(frozen=True)
class ProtocolConfig:
    """What to run: rules, ε grid, T and N_batch, seed, end to end, tie-break, sampling."""

    rules: tuple[str, ...] = PAPER_RULES
    epsilons: tuple[float, ...] = EPSILON_GRID
    settings: SimulationSettings = field(default_factory=SimulationSettings)
    seed: int = DEFAULT_SEED
    end_to_end: bool = True
    tie_break: TieBreak = "smallest"
    samples: SampleSharing = "shared"
    #: Samples are asked for in chunks of whole dishes of at most this many
    #: instances (memory stays flat). A split larger than this is answered
    #: chunk by chunk, which changes the simulator's draws for that split.
    chunk_items: int = DETECTION_CHUNK

    def __post_init__(self) -> None:
        for rule in self.rules:
            if rule not in RULE_NAMES:
                raise ValueError(f"unknown rule {rule!r}; expected one of {', '.join(RULE_NAMES)}")
        if not self.rules:
            raise ValueError("at least one rule is needed")
        repeated = sorted({r for r in self.rules if self.rules.count(r) > 1})
        if repeated:
            raise ValueError(f"rules are listed more than once: {', '.join(repeated)}")
        if self.tie_break not in TIE_BREAKS:
            raise ValueError(
                f"unknown tie-break {self.tie_break!r}; expected one of {', '.join(TIE_BREAKS)}"
            )
        if self.samples not in SAMPLE_SHARING:
            raise ValueError(
                f"unknown sample sharing {self.samples!r}; "
                f"expected one of {', '.join(SAMPLE_SHARING)}"
            )
        if len(set(self.epsilons)) != len(self.epsilons):
            raise ValueError("the ε grid lists a value more than once")
        if not self.epsilons:
            raise ValueError("the ε grid is empty")
        for eps in self.epsilons:
            if not 0.0 < eps <= 1.0:
                raise ValueError(f"epsilon must be in (0, 1], got {eps}")
        if self.chunk_items < 1:
            raise ValueError(f"chunk_items must be >= 1, got {self.chunk_items}")


@dataclass(frozen=True)
class SweepPoint:
    """One ε of the sweep and the calibration-dish result at it."""

    epsilon: float | None
    confusion: Confusion


@dataclass
class ProtocolResult:
    """Everything the protocol produced; tables and reports are computed from it."""

    backend_name: str
    backend_model: str
    simulated: bool
    config: ProtocolConfig
    calibration: CalibrationData
    #: The samples of each split (with ``samples="per-rule"``: the first rule's);
    #: empty when the run kept no tables (``keep_tables=False``).
    samples: dict[Split, SplitSamples]
    #: (module, rule) → the calibration-dish result at every ε.
    sweep: dict[tuple[str, str], list[SweepPoint]]
    best_epsilon: dict[tuple[str, str], float | None]
    #: (module, rule, split) → result at the best ε.
    results: dict[tuple[str, str, Split], Confusion]
    #: (rule, split) → timestep-level result of both modules together.
    end_to_end: dict[tuple[str, Split], EndToEndOutcome]
    #: Every decision table (empty when the run kept no tables).
    tables: list[DecisionTable]
    #: Instances (plate image, target) per split.
    n_items: dict[Split, int] = field(default_factory=dict)


def select_best(points: Sequence[SweepPoint], tie_break: TieBreak = "smallest") -> SweepPoint:
    """Best ε: highest nMCC, then highest SR, then the smallest (or largest) ε.

    A sweep point without ε (a rule that takes none) sorts as ε = 0.
    """
    if not points:
        raise ValueError("cannot select the best ε of an empty sweep")
    if tie_break not in TIE_BREAKS:
        raise ValueError(f"unknown tie-break {tie_break!r}; expected one of {TIE_BREAKS}")
    sign = -1.0 if tie_break == "smallest" else 1.0

    def key(point: SweepPoint) -> tuple[float, float, float]:
        c = point.confusion
        # Rounded so that floating-point noise in nMCC cannot break a real tie.
        return (round(c.nmcc, 10), round(c.success_rate, 10), sign * (point.epsilon or 0.0))

    return max(points, key=key)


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
        calibration_dishes = split_dishes(dishes, "calibration")
        test_dishes = split_dishes(dishes, "test")
        _check_splits(bool(calibration_dishes), bool(test_dishes))
        run.calibrate(calibration_dishes, keep_datasets=True)
        return run.keeping_tables(calibration_dishes, test_dishes)
    # Dishes are read as they are needed, never all held at once: a lazy
    # sequence of a million items stays lazy.
    calibration_view, test_view = SplitView(dishes, "calibration"), SplitView(dishes, "test")
    _check_splits(bool(calibration_view), bool(test_view))
    run.calibrate(calibration_view, keep_datasets=False)
    return run.lean(calibration_view, test_view)


def _check_splits(calibration: bool, test: bool) -> None:
    if not calibration:
        raise ValueError(
            "no calibration dishes: the protocol tunes ε on dishes with split = calibration"
        )
    if not test:
        raise ValueError("no test dishes: the protocol evaluates on dishes with split = test")


class SplitView:
    """The dishes of one split of a sequence, read lazily each time it is iterated."""

    def __init__(self, dishes: Sequence[Dish], split: Split) -> None:
        self.dishes = dishes
        self.split = split

    def __iter__(self) -> Iterator[Dish]:
        return (dish for dish in self.dishes if dish.split == self.split)

    def __bool__(self) -> bool:
        return any(True for _ in self)

    def n_items(self) -> int:
        """Instances (plate images) in the split's dishes."""
        return sum(len(dish.images) for dish in self)


@dataclass
class _Run:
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
        # With per-rule samples, each rule reads its own block of trials.
        self.blocks = len(self.config.rules) if self.config.samples == "per-rule" else 1

    def calibrate(self, calibration_dishes: Iterable[Dish], keep_datasets: bool) -> None:
        """Section II-A: the calibration datasets and intervals (first draws of the rng).

        The calibration dishes are asked for in the same chunks of whole dishes
        as the samples (one chunk: one request, as before chunking). Without
        ``keep_datasets`` only the intervals are kept (see :func:`_intervals_only`).
        """
        parts: list[CalibrationData] = []
        for chunk in iter_dish_chunks(calibration_dishes, self.config.chunk_items):
            part = build_calibration(
                self.backend,
                [img for d in chunk for img in d.images],
                self.rng,
                self.labels,
                self.actions,
            )
            # Without the datasets, a chunk's part is cut down to its confidences at once.
            parts.append(part if keep_datasets else _intervals_only([part]))
        self.calibration = _merge_calibrations(parts) if keep_datasets else _intervals_only(parts)
        self.tick("calibration", 1)

    @property
    def intervals(self) -> CalibrationData:
        assert self.calibration is not None, "calibrate first"
        return self.calibration

    def grid(self, rule_name: str) -> Sequence[float | None]:
        """The ε values swept for ``rule_name`` (one None for rules without ε)."""
        return self.config.epsilons if rule_takes_epsilon(rule_name) else (None,)

    def rule(self, module: str, rule_name: str, epsilon: float | None) -> QueryRule:
        return make_rule(rule_name, epsilon, self.intervals.intervals(module))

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
        )
        parts = split_trial_blocks(drawn, self.blocks)
        features = [part.simulation_features() for part in parts]
        per_rule = {
            name: features[k if self.blocks > 1 else 0] for k, name in enumerate(self.config.rules)
        }
        return parts[0], per_rule

    # -------------------------------------------------------------- runs ---

    def sweep_runs(self, module: str, features: dict[str, SplitFeatures]) -> list[list[Stage]]:
        """One run per rule and ε of the grid, in rule order then ε order."""
        return [
            [Stage(module, self.rule(module, name, eps), features[name].features(module))]
            for name in self.config.rules
            for eps in self.grid(name)
        ]

    def test_runs(
        self,
        module: str,
        best: dict[tuple[str, str], float | None],
        features: dict[str, SplitFeatures],
    ) -> list[list[Stage]]:
        """One run per rule at its best ε."""
        return [
            [
                Stage(
                    module,
                    self.rule(module, name, best[(module, name)]),
                    features[name].features(module),
                )
            ]
            for name in self.config.rules
        ]

    def end_to_end_runs(
        self, best: dict[tuple[str, str], float | None], features: dict[str, SplitFeatures]
    ) -> list[list[Stage]]:
        """One run per rule: both modules at their best ε."""
        return [
            end_to_end_stages(
                features[name],
                {m: self.rule(m, name, best[(m, name)]) for m in MODULES},
            )
            for name in self.config.rules
        ]

    def simulate(
        self,
        features: dict[str, SplitFeatures],
        runs: list[list[Stage]],
        split: Split,
        mode: str,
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
        )

    def select(
        self, module: str, sweep_results: list[Confusion]
    ) -> tuple[dict[str, list[SweepPoint]], dict[str, SweepPoint]]:
        """The sweep points of each rule (in run order) and the best of each."""
        points: dict[str, list[SweepPoint]] = {}
        chosen: dict[str, SweepPoint] = {}
        results = iter(sweep_results)
        for name in self.config.rules:
            points[name] = [SweepPoint(eps, next(results)) for eps in self.grid(name)]
            chosen[name] = select_best(points[name], self.config.tie_break)
            self.tick(f"sweep {module} {name}", len(points[name]))
        return points, chosen

    def result(
        self,
        samples: dict[Split, SplitSamples],
        n_items: dict[Split, int],
        sweep: dict[tuple[str, str], list[SweepPoint]],
        best: dict[tuple[str, str], float | None],
        results: dict[tuple[str, str, Split], Confusion],
        end_to_end: dict[tuple[str, Split], EndToEndOutcome],
        tables: list[DecisionTable],
    ) -> ProtocolResult:
        return ProtocolResult(
            backend_name=self.backend.name,
            backend_model=self.backend.model,
            simulated=self.backend.simulated,
            config=self.config,
            calibration=self.intervals,
            samples=samples,
            sweep=sweep,
            best_epsilon=best,
            results=results,
            end_to_end=end_to_end,
            tables=tables,
            n_items=n_items,
        )

    # ------------------------------------------------------------ paths ---

    def keeping_tables(
        self, calibration_dishes: Sequence[Dish], test_dishes: Sequence[Dish]
    ) -> ProtocolResult:
        """Every split's samples and every decision table are kept (reports, logs)."""
        samples: dict[Split, SplitSamples] = {}
        features: dict[Split, dict[str, SplitFeatures]] = {}
        groups: tuple[tuple[Split, Sequence[Dish]], ...] = (
            ("calibration", calibration_dishes),
            ("test", test_dishes),
        )
        for split, group in groups:
            samples[split], features[split] = self.draw(group, self.rng)
            self.tick(f"samples ({split})", 1)

        tables: list[DecisionTable] = []
        sweep: dict[tuple[str, str], list[SweepPoint]] = {}
        best: dict[tuple[str, str], float | None] = {}
        results: dict[tuple[str, str, Split], Confusion] = {}
        for module in MODULES:
            swept = self.simulate(
                features["calibration"],
                self.sweep_runs(module, features["calibration"]),
                "calibration",
                "module",
                True,
            )
            points, chosen = self.select(module, [o.confusions[0] for o in swept])
            for name in self.config.rules:
                sweep[(module, name)] = points[name]
                best[(module, name)] = chosen[name].epsilon
                results[(module, name, "calibration")] = chosen[name].confusion
            tested = self.simulate(
                features["test"],
                self.test_runs(module, best, features["test"]),
                "test",
                "module",
                True,
            )
            swept_tables = iter(o.tables[0] for o in swept)
            for name, outcome in zip(self.config.rules, tested, strict=True):
                # Table order as the report and log expect: a rule's sweep, then its test.
                tables.extend(next(swept_tables) for _ in self.grid(name))
                tables.append(outcome.tables[0])
                results[(module, name, "test")] = outcome.confusions[0]
                self.tick(f"test {module} {name}", 1)

        end_to_end: dict[tuple[str, Split], EndToEndOutcome] = {}
        if self.config.end_to_end:
            by_split = {
                split: self.simulate(
                    features[split],
                    self.end_to_end_runs(best, features[split]),
                    split,
                    "end_to_end",
                    True,
                )
                for split in SPLITS
            }
            for k, name in enumerate(self.config.rules):
                for split in SPLITS:
                    outcome = by_split[split][k]
                    tables.extend(outcome.tables)
                    end_to_end[(name, split)] = outcome.end_to_end
                self.tick(f"end to end {name}", 1)
        n_items = {split: len(s.instances) for split, s in samples.items()}
        return self.result(samples, n_items, sweep, best, results, end_to_end, tables)

    def lean(self, calibration_dishes: SplitView, test_dishes: SplitView) -> ProtocolResult:
        """Metrics only, one chunk of dishes at a time (see :func:`run_protocol`)."""
        spill = _Spill()
        try:
            return self._lean(calibration_dishes, test_dishes, spill)
        finally:
            spill.close()

    def _lean(
        self, calibration_dishes: SplitView, test_dishes: SplitView, spill: _Spill
    ) -> ProtocolResult:
        chunk_items = self.config.chunk_items
        calibration_chunks = iter_dish_chunks(calibration_dishes, chunk_items)
        n_sweep = {m: sum(len(self.grid(r)) for r in self.config.rules) for m in MODULES}
        swept: dict[str, list[Confusion]] = {m: [_NO_DECISIONS] * n_sweep[m] for m in MODULES}
        # End to end needs the calibration chunks' features again, at the best
        # ε. Up to KEPT_FEATURES_ITEMS instances stay in memory; the rest go to
        # an anonymous temporary file, read back in order: memory stays
        # bounded, and no backend is asked for a sample twice.
        kept: list[dict[str, SplitFeatures] | None] = []
        budget = KEPT_FEATURES_ITEMS // self.blocks
        for chunk in calibration_chunks:
            features = self.features(chunk, self.rng)
            size = sum(len(d.images) for d in chunk)
            if size <= budget:
                kept.append(features)
                budget -= size
            else:
                kept.append(None)
                spill.put(features)
            for module in MODULES:
                outcomes = self.simulate(
                    features, self.sweep_runs(module, features), "calibration", "module", False
                )
                swept[module] = [
                    a + o.confusions[0] for a, o in zip(swept[module], outcomes, strict=True)
                ]
        self.tick("samples (calibration)", 1)

        sweep: dict[tuple[str, str], list[SweepPoint]] = {}
        best: dict[tuple[str, str], float | None] = {}
        results: dict[tuple[str, str, Split], Confusion] = {}
        for module in MODULES:
            points, chosen = self.select(module, swept[module])
            for name in self.config.rules:
                sweep[(module, name)] = points[name]
                best[(module, name)] = chosen[name].epsilon
                results[(module, name, "calibration")] = chosen[name].confusion

        rules = self.config.rules
        tested = {m: [_NO_DECISIONS] * len(rules) for m in MODULES}
        together: dict[Split, list[EndToEndOutcome]] = {
            split: [_NO_OUTCOME] * len(rules) for split in SPLITS
        }
        for chunk in iter_dish_chunks(test_dishes, chunk_items):
            features = self.features(chunk, self.rng)
            for module in MODULES:
                outcomes = self.simulate(
                    features, self.test_runs(module, best, features), "test", "module", False
                )
                tested[module] = [
                    a + o.confusions[0] for a, o in zip(tested[module], outcomes, strict=True)
                ]
            if self.config.end_to_end:
                outcomes = self.simulate(
                    features, self.end_to_end_runs(best, features), "test", "end_to_end", False
                )
                together["test"] = [
                    _add(a, o.end_to_end) for a, o in zip(together["test"], outcomes, strict=True)
                ]
        self.tick("samples (test)", 1)
        for module in MODULES:
            for name, confusion in zip(rules, tested[module], strict=True):
                results[(module, name, "test")] = confusion
                self.tick(f"test {module} {name}", 1)

        end_to_end: dict[tuple[str, Split], EndToEndOutcome] = {}
        if self.config.end_to_end:
            for features_kept in kept:
                features = features_kept if features_kept is not None else spill.get()
                outcomes = self.simulate(
                    features,
                    self.end_to_end_runs(best, features),
                    "calibration",
                    "end_to_end",
                    False,
                )
                together["calibration"] = [
                    _add(a, o.end_to_end)
                    for a, o in zip(together["calibration"], outcomes, strict=True)
                ]
            for k, name in enumerate(rules):
                for split in SPLITS:
                    end_to_end[(name, split)] = together[split][k]
                self.tick(f"end to end {name}", 1)
        n_items: dict[Split, int] = {
            "calibration": calibration_dishes.n_items(),
            "test": test_dishes.n_items(),
        }
        return self.result({}, n_items, sweep, best, results, end_to_end, [])


def _merge_calibrations(parts: Sequence[CalibrationData]) -> CalibrationData:
    """The calibration datasets of consecutive chunks of dishes as one."""
    if len(parts) == 1:
        return parts[0]

    def merge(data: Sequence[ModuleCalibration]) -> ModuleCalibration:
        width = max(d.outputs.token_ids.shape[-1] for d in data)
        outputs = OutputArrays(
            data[0].outputs.vocabulary,
            np.concatenate([_pad_rank(d.outputs.token_ids, width, NO_TOKEN) for d in data]),
            np.concatenate([_pad_rank(d.outputs.confidences, width, np.nan) for d in data]),
        )
        return ModuleCalibration(
            tuple(i for d in data for i in d.instance_ids),
            outputs,
            tuple(g for d in data for g in d.ground_truth),
            np.concatenate([d.identified for d in data]),
            ConfidenceIntervals.from_confidences(
                outputs.top_confidences, outputs.second_confidences
            ),
        )

    return CalibrationData(merge([p.m1_data for p in parts]), merge([p.m2_data for p in parts]))


def _intervals_only(parts: Sequence[CalibrationData]) -> CalibrationData:
    """The intervals over every chunk's calibration data, without the datasets.

    Each module keeps, as its "dataset", only the top and second confidences
    (as a two-column output with no token ids or instance ids), so merging
    chunks costs 16 bytes per entry; the intervals are computed exactly as
    from the full datasets. ``entries()`` of such data is empty.
    """

    def reduce(data: Sequence[ModuleCalibration]) -> ModuleCalibration:
        top = np.concatenate([d.outputs.top_confidences for d in data])
        second = np.concatenate([d.outputs.second_confidences for d in data])
        confidences = np.stack([top, second], axis=-1)
        ids = np.full(confidences.shape, NO_TOKEN, dtype=np.int64)
        return ModuleCalibration(
            (),
            OutputArrays(data[0].outputs.vocabulary, ids, confidences),
            (),
            np.zeros(0, dtype=bool),
            ConfidenceIntervals.from_confidences(top, second),
        )

    return CalibrationData(reduce([p.m1_data for p in parts]), reduce([p.m2_data for p in parts]))


def _pad_rank(array: np.ndarray, width: int, fill: float) -> np.ndarray:
    missing = width - array.shape[-1]
    if missing == 0:
        return array
    return np.pad(array, [(0, 0)] * (array.ndim - 1) + [(0, missing)], constant_values=fill)


class _Spill:
    """Features written to an anonymous temporary file, read back in the same order."""

    def __init__(self) -> None:
        self.file: IO[bytes] | None = None
        self.reading = False

    def put(self, features: dict[str, SplitFeatures]) -> None:
        if self.file is None:
            # Made on first use: runs that fit in memory never touch the disk.
            # Closed by close(), which lean() calls whatever happens.
            self.file = tempfile.TemporaryFile()  # noqa: SIM115
        pickle.dump(features, self.file, protocol=pickle.HIGHEST_PROTOCOL)

    def get(self) -> dict[str, SplitFeatures]:
        assert self.file is not None, "nothing was spilled"
        if not self.reading:
            self.file.seek(0)
            self.reading = True
        features: dict[str, SplitFeatures] = pickle.load(self.file)
        return features

    def close(self) -> None:
        if self.file is not None:
            self.file.close()


#: Calibration instances whose features a lean run keeps in memory for its
#: end-to-end pass (about 1 KB each with shared samples); beyond, they are
#: spilled to a temporary file.
KEPT_FEATURES_ITEMS = 131_072
_NO_DECISIONS = Confusion(0, 0, 0, 0)
_NO_OUTCOME = EndToEndOutcome(_NO_DECISIONS, 0, 0)


def _add(a: EndToEndOutcome, b: EndToEndOutcome) -> EndToEndOutcome:
    """Two end-to-end outcomes over disjoint dishes, together."""
    return EndToEndOutcome(
        a.confusion + b.confusion, a.successes + b.successes, a.questions + b.questions
    )


def progress_steps(config: ProtocolConfig) -> int:
    """How many progress ticks :func:`run_protocol` makes (for a progress bar's total)."""
    per_module = sum(
        (len(config.epsilons) if rule_takes_epsilon(r) else 1) + 1 for r in config.rules
    )
    return 3 + 2 * per_module + (len(config.rules) if config.end_to_end else 0)
