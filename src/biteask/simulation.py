"""The offline simulation of Section IV-A.

For every dish, item by item, for up to T timesteps: the module is run (one
trial for Rule 1a and the baseline, N_batch trials for Rules 1b and 2), the
rule decides whether to ask, and

* a query always succeeds (the person answers correctly);
* not asking and being right is a success (for batch rules: the majority top
  token matches the ground truth);
* not asking and being wrong is a failure, and the module is rerun on the same
  item at the next timestep; after T timesteps the item fails.

Every decision is kept in a :class:`DecisionTable` (one row per module,
item and timestep), which is what metrics and reports read.

Samples are drawn once per split and shared by every rule and ε (trial
``(t−1)·N_batch + j`` is batch trial j of timestep t; single-trial rules use
j = 0), so rules are compared on the same model answers.

The simulation advances all dishes of a split in lockstep, item position by
item position and timestep by timestep, so its cost is linear in the number
of items with a small constant; each dish is one workload session (its query
history starts empty). :func:`simulate_runs` goes further and advances many
*runs* (rules, ε values) in the same lockstep: a lane is one (run, dish)
pair, so a whole ε sweep costs one pass instead of one pass per ε.

Samples are asked for in chunks of whole dishes (at most ``chunk_items``
instances each, :func:`chunk_dishes`), so memory stays flat at any scale; a
split that fits in one chunk is asked in one request per module, as before
chunking existed.
"""

from __future__ import annotations

import copy
from collections.abc import Iterable, Iterator, Sequence
from dataclasses import dataclass, field
from functools import cached_property

import numpy as np

from biteask.backends.base import ActionRequests, Backend, DetectionRequests
from biteask.backends.batching import ask_actions, detect_foods
from biteask.calibration import gather_detections, resolve_targets
from biteask.foods import Dish, FoodCatalog, PlateImage
from biteask.metrics import Confusion, EndToEndOutcome
from biteask.outputs import NO_TOKEN, BoolArray, FloatArray, IntArray, OutputArrays, Vocabulary
from biteask.rules import QueryRule, Rule1a, Rule1b, Rule2, TimestepFeatures, Verdicts
from biteask.workload import QueryType, WorkloadModel

MODULES: tuple[str, ...] = ("m1", "m2")
QUERY_TYPE_OF_MODULE: dict[str, QueryType] = {"m1": "label", "m2": "action"}
#: The per-decision columns of a :class:`DecisionTable` (besides its quantities).
DECISION_COLUMNS: tuple[str, ...] = (
    "dish",
    "position",
    "instance",
    "timestep",
    "clock",
    "queried",
    "correct",
    "workload",
    "answer",
)
#: Instances per request batch in the simulation: samples are asked for in
#: chunks of whole dishes of at most this many instances (bounds memory at any
#: scale; a larger split is asked chunk by chunk).
DETECTION_CHUNK = 4096


@dataclass(frozen=True)
class SimulationSettings:
    """T (timesteps per item) and N_batch (trials per timestep for batch rules)."""

    max_timesteps: int = 5
    n_batch: int = 10

    def __post_init__(self) -> None:
        if self.max_timesteps < 1:
            raise ValueError(f"T (max timesteps) must be >= 1, got {self.max_timesteps}")
        if self.n_batch < 1:
            raise ValueError(f"N_batch must be >= 1, got {self.n_batch}")

    @property
    def n_trials(self) -> int:
        """Samples per module and instance: T × N_batch."""
        return self.max_timesteps * self.n_batch


@dataclass(frozen=True)
class ModuleSamples:
    """One module's answers on every instance of a split, per trial.

    ``outputs`` has shape ``(n_instances, T·N_batch, k)``; ``truth`` holds the
    ground-truth token id per instance.
    """

    outputs: OutputArrays
    truth: IntArray
    settings: SimulationSettings

    @property
    def correct(self) -> BoolArray:
        """Whether each trial's top token is the ground truth, ``(n, T·N_batch)``."""
        result: BoolArray = self.outputs.top_ids == self.truth[:, None]
        return result

    def batches(self) -> OutputArrays:
        """The outputs reshaped to ``(n, T, N_batch, k)``."""
        n, _, k = self.outputs.token_ids.shape
        shape = (n, self.settings.max_timesteps, self.settings.n_batch, k)
        return OutputArrays(
            self.outputs.vocabulary,
            self.outputs.token_ids.reshape(shape),
            self.outputs.confidences.reshape(shape),
        )


@dataclass(frozen=True)
class ModuleFeatures:
    """Per-instance, per-timestep features and correctness, ``(n_instances, T)``."""

    features: TimestepFeatures
    correct_single: BoolArray
    correct_majority: BoolArray
    vocabulary: Vocabulary

    @classmethod
    def from_samples(cls, samples: ModuleSamples) -> ModuleFeatures:
        """Features of every timestep's batch."""
        features = TimestepFeatures.from_batch(samples.batches())
        n_batch = samples.settings.n_batch
        correct_single = samples.correct[:, ::n_batch]
        correct_majority = features.majority_id == samples.truth[:, None]
        return cls(features, correct_single, correct_majority, samples.outputs.vocabulary)

    def correct_for(self, rule: QueryRule) -> BoolArray:
        """Correctness as the rule sees it: majority token for batch rules, else trial 0."""
        return self.correct_majority if rule.uses_batch else self.correct_single

    def compact(self) -> ModuleFeatures:
        """The same features in arrays of their own.

        Some arrays are views into the raw outputs (the top token of trial 0,
        trial-0 correctness); copying them lets the outputs be freed.
        """
        return ModuleFeatures(
            TimestepFeatures(*(_own(getattr(self.features, n)) for n in _FEATURE_NAMES)),
            _own(self.correct_single),
            _own(self.correct_majority),
            self.vocabulary,
        )


@dataclass(frozen=True)
class SplitSamples:
    """Everything the simulation needs for one split: instances, layout, samples."""

    instances: tuple[PlateImage, ...]
    dishes: tuple[Dish, ...]
    #: ``layout[d, p]`` — instance index of item p of dish d, or -1.
    layout: IntArray
    m1: ModuleSamples
    #: m2 asked about the label m1 gave in the same trial.
    m2: ModuleSamples
    #: m2 asked about the ground-truth label (what it gets after an m1 query).
    m2_on_truth: ModuleSamples
    #: m1's label id per (instance, trial), in ``label_vocabulary``.
    m1_labels: IntArray
    label_vocabulary: Vocabulary
    action_vocabulary: Vocabulary

    # Features are computed once per split and shared by every rule and ε.
    @cached_property
    def m1_features(self) -> ModuleFeatures:
        """Per-timestep features of m1."""
        return ModuleFeatures.from_samples(self.m1)

    @cached_property
    def m2_features(self) -> ModuleFeatures:
        """Per-timestep features of m2 asked about m1's labels."""
        return ModuleFeatures.from_samples(self.m2)

    @cached_property
    def m2_on_truth_features(self) -> ModuleFeatures:
        """Per-timestep features of m2 asked about the true labels."""
        return ModuleFeatures.from_samples(self.m2_on_truth)

    def features(self, module: str) -> ModuleFeatures:
        """The features of ``module`` ("m1" or "m2", m2 on m1's labels)."""
        return self.m1_features if module == "m1" else self.m2_features

    def simulation_features(self) -> SplitFeatures:
        """What the simulation reads of this split (compact: no view keeps raw outputs alive)."""
        return SplitFeatures(
            self.layout,
            len(self.instances),
            self.m1_features.compact(),
            self.m2_features.compact(),
            self.m2_on_truth_features.compact(),
        )


@dataclass(frozen=True)
class SplitFeatures:
    """What the simulation reads of a split: its layout and per-module features.

    Far smaller than :class:`SplitSamples` (``(n, T)`` arrays instead of
    ``(n, T·N_batch, k)`` outputs), so a study or a large run can keep this
    and drop the model answers.
    """

    #: ``layout[d, p]`` — instance index of item p of dish d, or -1.
    layout: IntArray
    n_instances: int
    m1: ModuleFeatures
    #: m2 asked about the label m1 gave in the same trial.
    m2: ModuleFeatures
    #: m2 asked about the ground-truth label (what it gets after an m1 query).
    m2_on_truth: ModuleFeatures

    def features(self, module: str) -> ModuleFeatures:
        """The features of ``module`` ("m1" or "m2", m2 on m1's labels)."""
        return self.m1 if module == "m1" else self.m2


def chunk_dishes(dishes: Iterable[Dish], chunk_items: int) -> list[tuple[Dish, ...]]:
    """Consecutive dishes grouped into chunks of at most ``chunk_items`` instances.

    A chunk holds whole dishes only (a dish is one workload session), and at
    least one dish, so a dish larger than ``chunk_items`` is a chunk of its own.
    """
    return list(iter_dish_chunks(dishes, chunk_items))


def iter_dish_chunks(dishes: Iterable[Dish], chunk_items: int) -> Iterator[tuple[Dish, ...]]:
    """:func:`chunk_dishes`, one chunk at a time (``dishes`` is read lazily)."""
    if chunk_items < 1:
        raise ValueError(f"chunk_items must be >= 1, got {chunk_items}")
    current: list[Dish] = []
    size = 0
    for dish in dishes:
        if current and size + len(dish.images) > chunk_items:
            yield tuple(current)
            current, size = [], 0
        current.append(dish)
        size += len(dish.images)
    if current:
        yield tuple(current)


def dish_layout(dishes: Sequence[Dish]) -> tuple[tuple[PlateImage, ...], IntArray]:
    """Flatten dishes into instances and a (dish, position) → instance table."""
    instances: list[PlateImage] = []
    width = max((len(d.images) for d in dishes), default=0)
    layout = np.full((len(dishes), width), -1, dtype=np.int64)
    for d, dish in enumerate(dishes):
        for p, image in enumerate(dish.images):
            layout[d, p] = len(instances)
            instances.append(image)
    return tuple(instances), layout


def collect_split_samples(
    backend: Backend,
    dishes: Sequence[Dish],
    catalog: FoodCatalog,
    settings: SimulationSettings,
    rng: np.random.Generator,
    label_vocabulary: Vocabulary,
    action_vocabulary: Vocabulary,
    blocks: int = 1,
    chunk_items: int = DETECTION_CHUNK,
) -> SplitSamples:
    """Ask the backend for T·N_batch trials of m1 and m2 on every instance of ``dishes``.

    With ``blocks > 1`` it asks for ``blocks`` times as many trials (fresh
    answers for each of several rules); :func:`split_trial_blocks` cuts them.
    The dishes are asked for in chunks of whole dishes (:func:`chunk_dishes`);
    substitutes are drawn from ``rng`` chunk by chunk, in dish order.
    """
    if blocks < 1:
        raise ValueError(f"blocks must be >= 1, got {blocks}")
    chunks = chunk_dishes(dishes, chunk_items) or [tuple(dishes)]
    parts = [
        _collect_chunk(
            backend,
            chunk,
            settings,
            rng,
            label_vocabulary,
            action_vocabulary,
            blocks,
            chunk_items,
        )
        for chunk in chunks
    ]
    if len(parts) == 1:
        return parts[0]
    return _concatenate(parts, tuple(dishes))


def _collect_chunk(
    backend: Backend,
    dishes: tuple[Dish, ...],
    settings: SimulationSettings,
    rng: np.random.Generator,
    label_vocabulary: Vocabulary,
    action_vocabulary: Vocabulary,
    blocks: int,
    chunk_items: int,
) -> SplitSamples:
    """The samples of one chunk of dishes (see :func:`collect_split_samples`)."""
    instances, layout = dish_layout(dishes)
    n, trials = len(instances), settings.n_trials * blocks
    # m1 answers with one ranked list per item on the plate; only the one that
    # stands for the target is kept, so ask in chunks to bound memory (a chunk
    # of dishes is split further only when a single dish is larger than it).
    resolved = [
        resolve_instance_outputs(
            detect_foods(backend, DetectionRequests(chunk, "simulation", trials), label_vocabulary),
            chunk,
            label_vocabulary,
            rng,
        )
        for chunk in (instances[start : start + chunk_items] for start in range(0, n, chunk_items))
    ]
    width = max(part.token_ids.shape[-1] for part, _ in resolved)
    m1_outputs = OutputArrays(
        label_vocabulary,
        np.concatenate([_pad(part.token_ids, width, NO_TOKEN) for part, _ in resolved]),
        np.concatenate([_pad(part.confidences, width, np.nan) for part, _ in resolved]),
    )
    truth_labels = np.concatenate([truth for _, truth in resolved])
    m1 = ModuleSamples(m1_outputs, truth_labels, settings)
    # NO_TOKEN where m1 named nothing: m2 is then not asked (see ask_actions).
    m1_labels = m1_outputs.top_ids.copy()

    image_index = np.repeat(np.arange(n), trials)
    target_index = np.array(
        [img.items.index(img.target) for img in instances], dtype=np.int64
    ).repeat(trials)
    trial_index = np.tile(np.arange(trials), n)
    truth_actions = np.array(
        [action_vocabulary.id(img.target.action) for img in instances], dtype=np.int64
    )

    def ask(label_ids: IntArray, rows: IntArray) -> OutputArrays:
        return ask_actions(
            backend,
            ActionRequests(
                instances,
                image_index[rows],
                target_index[rows],
                label_ids[rows],
                trial_index[rows],
                label_vocabulary,
                "simulation",
            ),
            action_vocabulary,
        )

    every = np.arange(n * trials)
    flat_labels = m1_labels.reshape(-1)
    on_m1 = ask(flat_labels, every)
    m2 = ModuleSamples(_reshape(on_m1, n, trials), truth_actions, settings)
    # After an m1 query m2 hears the true label; ask only where m1 named another.
    truth_flat = truth_labels.repeat(trials)
    differs = np.flatnonzero(flat_labels != truth_flat)
    ids = on_m1.token_ids.copy()
    conf = on_m1.confidences.copy()
    if differs.size:
        extra = ask(truth_flat, differs)
        ids[differs], conf[differs] = extra.token_ids, extra.confidences
    m2_truth = ModuleSamples(
        _reshape(OutputArrays(action_vocabulary, ids, conf), n, trials), truth_actions, settings
    )
    return SplitSamples(
        instances,
        tuple(dishes),
        layout,
        m1,
        m2,
        m2_truth,
        m1_labels,
        label_vocabulary,
        action_vocabulary,
    )


def _concatenate(parts: Sequence[SplitSamples], dishes: tuple[Dish, ...]) -> SplitSamples:
    """The samples of consecutive chunks of dishes as one split."""
    instances, layout = dish_layout(dishes)

    def join(modules: Sequence[ModuleSamples]) -> ModuleSamples:
        width = max(m.outputs.token_ids.shape[-1] for m in modules)
        return ModuleSamples(
            OutputArrays(
                modules[0].outputs.vocabulary,
                np.concatenate([_pad(m.outputs.token_ids, width, NO_TOKEN) for m in modules]),
                np.concatenate([_pad(m.outputs.confidences, width, np.nan) for m in modules]),
            ),
            np.concatenate([m.truth for m in modules]),
            modules[0].settings,
        )

    return SplitSamples(
        instances,
        dishes,
        layout,
        join([p.m1 for p in parts]),
        join([p.m2 for p in parts]),
        join([p.m2_on_truth for p in parts]),
        np.concatenate([p.m1_labels for p in parts]),
        parts[0].label_vocabulary,
        parts[0].action_vocabulary,
    )


def split_trial_blocks(samples: SplitSamples, blocks: int) -> list[SplitSamples]:
    """Cut samples drawn with ``blocks`` trial blocks into one SplitSamples per block.

    Block k holds trials ``k·T·N_batch … (k+1)·T·N_batch − 1`` of every
    instance, renumbered from 0. With one block the samples come back as they are.
    """
    if blocks == 1:
        return [samples]
    per_block = samples.m1.settings.n_trials
    total = samples.m1.outputs.token_ids.shape[1]
    if total != per_block * blocks:
        raise ValueError(f"samples hold {total} trials, not {blocks} blocks of {per_block}")

    def cut(module: ModuleSamples, k: int) -> ModuleSamples:
        part = slice(k * per_block, (k + 1) * per_block)
        outputs = module.outputs
        return ModuleSamples(
            OutputArrays(
                outputs.vocabulary, outputs.token_ids[:, part], outputs.confidences[:, part]
            ),
            module.truth,
            module.settings,
        )

    return [
        SplitSamples(
            samples.instances,
            samples.dishes,
            samples.layout,
            cut(samples.m1, k),
            cut(samples.m2, k),
            cut(samples.m2_on_truth, k),
            samples.m1_labels[:, k * per_block : (k + 1) * per_block],
            samples.label_vocabulary,
            samples.action_vocabulary,
        )
        for k in range(blocks)
    ]


def _pad(array: np.ndarray, width: int, fill: float) -> np.ndarray:
    """Pad the rank axis (last) of ``array`` to ``width``."""
    missing = width - array.shape[-1]
    if missing == 0:
        return array
    pad = [(0, 0)] * (array.ndim - 1) + [(0, missing)]
    return np.pad(array, pad, constant_values=fill)


def _reshape(arrays: OutputArrays, n: int, trials: int) -> OutputArrays:
    k = arrays.token_ids.shape[-1]
    return OutputArrays(
        arrays.vocabulary,
        arrays.token_ids.reshape(n, trials, k),
        arrays.confidences.reshape(n, trials, k),
    )


def resolve_instance_outputs(
    detections: OutputArrays,
    instances: Sequence[PlateImage],
    vocabulary: Vocabulary,
    rng: np.random.Generator,
) -> tuple[OutputArrays, IntArray]:
    """m1's output standing for each instance's target in every trial (substitute rule).

    ``detections`` has shape ``(n, trials, d, k)``; returns outputs
    ``(n, trials, k)`` and the target label id per instance.
    """
    n, trials, d, _ = detections.token_ids.shape
    plate_width = max((len(img.items) for img in instances), default=1)
    plate = np.full((n, plate_width), NO_TOKEN, dtype=np.int64)
    for i, img in enumerate(instances):
        plate[i, : len(img.items)] = [vocabulary.id(label) for label in img.labels]
    target = np.array([vocabulary.id(img.target.label) for img in instances], dtype=np.int64)
    chosen, _ = resolve_targets(
        detections.top_ids.reshape(n * trials, d),
        np.repeat(plate, trials, axis=0),
        np.repeat(target, trials)[:, None],
        rng,
    )
    picked = gather_detections(detections, chosen[:, 0].reshape(n, trials, 1))
    return (
        OutputArrays(vocabulary, picked.token_ids[:, :, 0], picked.confidences[:, :, 0]),
        target,
    )


@dataclass
class DecisionTable:
    """Decisions of one run (one module, rule, ε, split and mode), as columns.

    Row order is dish, item position, timestep. ``instance`` indexes the
    split's instances; ``answer`` is the module's answer token id (trial 0, or
    the batch's majority for batch rules).
    """

    module: str
    rule: str
    epsilon: float | None
    split: str
    mode: str
    dish: IntArray
    position: IntArray
    instance: IntArray
    timestep: IntArray
    clock: IntArray
    queried: BoolArray
    correct: BoolArray
    workload: FloatArray
    answer: IntArray
    quantities: dict[str, FloatArray] = field(default_factory=dict)

    def __len__(self) -> int:
        return len(self.queried)

    def confusion(self) -> Confusion:
        """TP, TN, FP, FN over the table's decisions."""
        return Confusion.from_arrays(self.queried, self.correct)


@dataclass(frozen=True)
class Stage:
    """One module's step within a timestep: its rule and what it sees.

    ``after_query`` are the features (and correctness) the module has where
    the previous stage of the same timestep asked the person — for m2, its
    answers about the true label.
    """

    module: str
    rule: QueryRule
    features: ModuleFeatures
    after_query: ModuleFeatures | None = None


@dataclass(frozen=True)
class RunOutcome:
    """What one run of :func:`simulate_runs` gave.

    ``confusions`` has one entry per stage (module); ``end_to_end`` is the
    timestep-level outcome of all stages together (with one stage, that
    stage's own outcome); ``tables`` holds one decision table per stage, or
    nothing when tables were not kept.
    """

    confusions: tuple[Confusion, ...]
    end_to_end: EndToEndOutcome
    tables: tuple[DecisionTable, ...] = ()


def simulate_module(
    layout: IntArray,
    module_features: ModuleFeatures,
    rule: QueryRule,
    workload_model: WorkloadModel,
    module: str,
    split: str,
    max_timesteps: int,
) -> DecisionTable:
    """Run one rule on one module over every dish of a split (all dishes in lockstep)."""
    stage = Stage(module, rule, module_features)
    (table,) = simulate_stages(layout, [stage], workload_model, split, max_timesteps, "module")
    return table


def simulate_end_to_end(
    samples: SplitSamples | SplitFeatures,
    rules: dict[str, QueryRule],
    workload_model: WorkloadModel,
    split: str,
    max_timesteps: int,
) -> tuple[DecisionTable, DecisionTable]:
    """Both modules in order at every timestep; an item succeeds only if both end up right.

    m1 decides first; m2 then hears the true label if m1 asked, else m1's own
    label. Both questions count in the same workload session. Returns the two
    modules' decision tables (mode ``end_to_end``); their rows pair up.
    """
    features = samples if isinstance(samples, SplitFeatures) else samples.simulation_features()
    m1, m2 = simulate_stages(
        features.layout,
        end_to_end_stages(features, rules),
        workload_model,
        split,
        max_timesteps,
        "end_to_end",
    )
    return m1, m2


def end_to_end_stages(features: SplitFeatures, rules: dict[str, QueryRule]) -> list[Stage]:
    """The two stages of an end-to-end run: m1, then m2 (told the truth after an m1 query)."""
    return [
        Stage("m1", rules["m1"], features.m1),
        Stage("m2", rules["m2"], features.m2, features.m2_on_truth),
    ]


def simulate_stages(
    layout: IntArray,
    stages: Sequence[Stage],
    workload_model: WorkloadModel,
    split: str,
    max_timesteps: int,
    mode: str,
) -> list[DecisionTable]:
    """One run of the simulation engine (see :func:`simulate_runs`); its decision tables."""
    (outcome,) = simulate_runs(layout, [stages], workload_model, split, max_timesteps, mode)
    return list(outcome.tables)


# Rules whose decide_many reads ε only as ``self.epsilon`` in elementwise
# comparisons (w < ε, G > w·ε): runs of one of them that differ only in ε can
# decide in one call with a per-lane ε array. tests/test_study_engine.py holds
# such merged runs equal, bit for bit, to separate runs.
_EPSILON_ELEMENTWISE: tuple[type, ...] = (Rule1a, Rule1b, Rule2)


def _merge_key(stage: Stage) -> tuple[object, ...] | None:
    """Stages with the same key may share one decide call (None: never merged)."""
    rule = stage.rule
    if type(rule) not in _EPSILON_ELEMENTWISE or rule.epsilon is None:
        return None
    intervals = getattr(rule, "intervals", None)
    return (type(rule), intervals, id(stage.features), id(stage.after_query))


@dataclass
class _Block:
    """Consecutive runs that decide together in one stage: runs ``start`` … ``stop − 1``."""

    start: int
    stop: int
    stages: list[Stage]
    #: A copy of the first rule that is given the ε of each lane (merged blocks only).
    lane_rule: QueryRule | None = None
    epsilons: FloatArray = field(default_factory=lambda: np.zeros(0))

    @classmethod
    def group(cls, stages: Sequence[Stage]) -> list[_Block]:
        """Split one stage of every run into blocks of mergeable consecutive runs."""
        blocks: list[_Block] = []
        for r, stage in enumerate(stages):
            key = _merge_key(stage)
            last = blocks[-1] if blocks else None
            if last is not None and key is not None and _merge_key(last.stages[0]) == key:
                last.stop = r + 1
                last.stages.append(stage)
            else:
                blocks.append(cls(r, r + 1, [stage]))
        for block in blocks:
            if len(block.stages) > 1:
                block.lane_rule = copy.copy(block.stages[0].rule)
                block.epsilons = np.array([s.rule.epsilon for s in block.stages], dtype=np.float64)
        return blocks

    @property
    def uses_batch(self) -> bool:
        return self.stages[0].rule.uses_batch

    def decide(self, features: TimestepFeatures, workload: FloatArray, runs: IntArray) -> Verdicts:
        """Verdicts of this block's lanes (``runs``: the run index of each lane)."""
        if self.lane_rule is None:
            return self.stages[0].rule.decide_many(features, workload)
        # The copy's ε becomes an array with each lane's own ε; the rule's
        # arithmetic is elementwise, so every lane decides as its run's rule would.
        self.lane_rule.__dict__["epsilon"] = self.epsilons[runs - self.start]
        return self.lane_rule.decide_many(features, workload)


def simulate_runs(
    layout: IntArray,
    runs: Sequence[Sequence[Stage]],
    workload_model: WorkloadModel,
    split: str,
    max_timesteps: int,
    mode: str,
    keep_tables: bool = True,
) -> list[RunOutcome]:
    """The simulation engine: many runs and every dish in lockstep, item by item, step by step.

    A run is a sequence of stages (one per module, in the order they decide);
    every run has the same modules in the same order. At each timestep the
    stages decide in order; the item succeeds when every stage asked or was
    right, else it is retried, up to ``max_timesteps``. All questions of one
    dish in one run share one workload session.

    Runs are independent: lane ``r · n_dishes + d`` is dish d of run r, and
    a run's outcome is exactly what it would be alone. Doing them together
    saves the per-step overhead (a sweep of ten ε is one pass, not ten), and
    consecutive runs of one rule that differ only in ε decide in one call.

    With ``keep_tables=False`` only the counts are kept (no decision tables),
    which is what a study of many seeds or a very large split needs.
    """
    if not runs:
        return []
    n_stages = len(runs[0])
    modules = [stage.module for stage in runs[0]]
    for run in runs:
        if [stage.module for stage in run] != modules:
            raise ValueError("every run must have the same modules in the same order")
    n_runs = len(runs)
    n_dishes, width = layout.shape
    tracker = workload_model.tracker(n_runs * n_dishes)
    clock = np.zeros(n_runs * n_dishes, dtype=np.int64)
    blocks = [_Block.group([run[k] for run in runs]) for k in range(n_stages)]
    # Where every run of a stage reads the same features, gather them once per step.
    shared = [
        len({(id(run[k].features), id(run[k].after_query)) for run in runs}) == 1
        for k in range(n_stages)
    ]
    edges = [np.array([b.start for b in bl] + [n_runs], dtype=np.int64) * n_dishes for bl in blocks]
    row_lanes: list[IntArray] = []
    row_queried: list[list[BoolArray]] = [[] for _ in range(n_stages)]
    row_correct: list[list[BoolArray]] = [[] for _ in range(n_stages)]
    columns: list[list[dict[str, list[np.ndarray]]]] = [[{} for _ in bl] for bl in blocks]
    quantities: list[list[dict[str, list[FloatArray]]]] = [[{} for _ in bl] for bl in blocks]
    for p in range(width):
        lanes = np.flatnonzero(np.tile(layout[:, p] >= 0, n_runs))
        for t in range(max_timesteps):
            if lanes.size == 0:
                break
            inst = layout[lanes % n_dishes, p]
            run_of = lanes // n_dishes
            done = np.ones(lanes.size, dtype=bool)
            asked_before = np.zeros(lanes.size, dtype=bool)
            row_lanes.append(lanes)
            for k in range(n_stages):
                query_type = QUERY_TYPE_OF_MODULE[modules[k]]
                w = tracker.predict(lanes, query_type)
                queried = np.empty(lanes.size, dtype=bool)
                correct = np.empty(lanes.size, dtype=bool)
                common = _gather(runs[0][k], inst, t, asked_before) if shared[k] else None
                bounds = np.searchsorted(lanes, edges[k])
                for b, block in enumerate(blocks[k]):
                    lo, hi = int(bounds[b]), int(bounds[b + 1])
                    if lo == hi:
                        continue
                    if common is not None and hi - lo == lanes.size:
                        feats = common[0]
                        ok = common[2] if block.uses_batch else common[1]
                    elif common is not None:
                        feats = _slice(common[0], lo, hi)
                        ok = (common[2] if block.uses_batch else common[1])[lo:hi]
                    else:
                        gathered = _gather(block.stages[0], inst[lo:hi], t, asked_before[lo:hi])
                        feats = gathered[0]
                        ok = gathered[2] if block.uses_batch else gathered[1]
                    verdicts = block.decide(feats, w[lo:hi], run_of[lo:hi])
                    queried[lo:hi] = verdicts.queried
                    correct[lo:hi] = ok
                    if keep_tables:
                        answer = feats.majority_id if block.uses_batch else feats.top_id
                        part = lanes[lo:hi]
                        for key, value in (
                            ("lane", part),
                            ("position", np.full_like(part, p)),
                            ("instance", inst[lo:hi]),
                            ("timestep", np.full_like(part, t + 1)),
                            ("clock", clock[part]),
                            ("queried", verdicts.queried),
                            ("correct", ok),
                            ("workload", w[lo:hi]),
                            ("answer", answer),
                        ):
                            columns[k][b].setdefault(key, []).append(value)
                        for key, value in verdicts.quantities.items():
                            quantities[k][b].setdefault(key, []).append(value)
                tracker.observe(lanes, query_type, queried)
                row_queried[k].append(queried)
                row_correct[k].append(correct)
                done &= queried | correct
                asked_before = queried
            tracker.tick(lanes)
            clock[lanes] += 1
            lanes = lanes[~done]
    outcomes = _outcomes(row_lanes, row_queried, row_correct, n_runs, n_dishes)
    if not keep_tables:
        return outcomes
    tables: list[list[DecisionTable]] = [[] for _ in runs]
    for k in range(n_stages):
        for b, block in enumerate(blocks[k]):
            for r, stage in zip(range(block.start, block.stop), block.stages, strict=True):
                tables[r].append(
                    _table(stage, columns[k][b], quantities[k][b], r, n_dishes, split, mode)
                )
    return [
        RunOutcome(o.confusions, o.end_to_end, tuple(t))
        for o, t in zip(outcomes, tables, strict=True)
    ]


def _gather(
    stage: Stage, inst: IntArray, t: int, asked_before: BoolArray
) -> tuple[TimestepFeatures, BoolArray, BoolArray]:
    """Features, trial-0 correctness and majority correctness of ``stage`` at timestep t.

    Where the previous stage asked, the stage sees its ``after_query`` features.
    """
    at = (inst, np.full_like(inst, t))
    source = stage.features
    feats = source.features.take(at)
    single, majority = source.correct_single[at], source.correct_majority[at]
    told = stage.after_query
    if told is not None:
        feats = _select(asked_before, told.features.take(at), feats)
        single = np.where(asked_before, told.correct_single[at], single)
        majority = np.where(asked_before, told.correct_majority[at], majority)
    return feats, single, majority


_FEATURE_NAMES = (
    "c_star",
    "c_bar_star",
    "s_top",
    "sigma_top",
    "s_second",
    "sigma_second",
    "top_id",
    "majority_id",
)


def _own(array: np.ndarray) -> np.ndarray:
    """``array``, copied if it is a view into a larger one."""
    return array.copy() if array.base is not None else array


def _slice(features: TimestepFeatures, lo: int, hi: int) -> TimestepFeatures:
    """Lanes ``lo`` … ``hi − 1`` of ``features`` (views, no copies)."""
    return TimestepFeatures(*(getattr(features, n)[lo:hi] for n in _FEATURE_NAMES))


def _outcomes(
    row_lanes: list[IntArray],
    row_queried: list[list[BoolArray]],
    row_correct: list[list[BoolArray]],
    n_runs: int,
    n_dishes: int,
) -> list[RunOutcome]:
    """Per-run confusions and end-to-end outcomes, counted from every decision."""
    run = np.concatenate(row_lanes) // n_dishes if row_lanes else np.zeros(0, dtype=np.int64)
    queried = [_join_bool(q) for q in row_queried]
    correct = [_join_bool(c) for c in row_correct]

    def counts(q: BoolArray, c: BoolArray) -> IntArray:
        # Column 0: silent and wrong (FN), 1: silent and right (TN),
        # 2: asked and wrong (TP), 3: asked and right (FP).
        code = run * 4 + q.astype(np.int64) * 2 + c.astype(np.int64)
        result: IntArray = np.bincount(code, minlength=4 * n_runs).reshape(n_runs, 4)
        return result

    def confusion(row: IntArray) -> Confusion:
        return Confusion(tp=int(row[2]), tn=int(row[1]), fp=int(row[3]), fn=int(row[0]))

    per_stage = [counts(q, c) for q, c in zip(queried, correct, strict=True)]
    # End to end (EndToEndOutcome): a timestep asked if some stage asked, and
    # succeeded only if every stage asked or was right.
    q_all, c_all = np.array(queried), np.array(correct)
    together = counts(np.any(q_all, axis=0), np.all(c_all, axis=0))
    successes = np.bincount(run[(q_all | c_all).all(axis=0)], minlength=n_runs)
    questions = np.bincount(run, weights=q_all.sum(axis=0), minlength=n_runs)
    return [
        RunOutcome(
            tuple(confusion(stage[r]) for stage in per_stage),
            EndToEndOutcome(confusion(together[r]), int(successes[r]), int(questions[r])),
        )
        for r in range(n_runs)
    ]


def _join_bool(parts: list[BoolArray]) -> BoolArray:
    return np.concatenate(parts) if parts else np.zeros(0, dtype=bool)


def _table(
    stage: Stage,
    parts: dict[str, list[np.ndarray]],
    quantity_parts: dict[str, list[FloatArray]],
    run: int,
    n_dishes: int,
    split: str,
    mode: str,
) -> DecisionTable:
    """The decision table of run ``run`` from its block's recorded columns."""
    lane = np.concatenate(parts["lane"]) if parts.get("lane") else np.zeros(0, dtype=np.int64)
    mine = np.flatnonzero(lane // n_dishes == run)
    cols = {
        k: np.concatenate(parts[k])[mine] if parts.get(k) else np.zeros(0, dtype=np.int64)
        for k in DECISION_COLUMNS
        if k != "dish"
    }
    cols["dish"] = lane[mine] % n_dishes
    order = np.lexsort((cols["timestep"], cols["position"], cols["dish"]))
    return DecisionTable(
        module=stage.module,
        rule=stage.rule.name,
        epsilon=stage.rule.epsilon,
        split=split,
        mode=mode,
        dish=cols["dish"][order],
        position=cols["position"][order],
        instance=cols["instance"][order],
        timestep=cols["timestep"][order],
        clock=cols["clock"][order],
        queried=cols["queried"][order].astype(bool),
        correct=cols["correct"][order].astype(bool),
        workload=cols["workload"][order].astype(np.float64),
        answer=cols["answer"][order],
        quantities={k: np.concatenate(v)[mine][order] for k, v in quantity_parts.items()},
    )


def _select(
    mask: BoolArray, when_true: TimestepFeatures, when_false: TimestepFeatures
) -> TimestepFeatures:
    """Elementwise choice between two feature sets."""
    return TimestepFeatures(
        *(np.where(mask, getattr(when_true, n), getattr(when_false, n)) for n in _FEATURE_NAMES)
    )
