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
history starts empty).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field
from functools import cached_property

import numpy as np

from biteask.backends.base import ActionRequests, Backend, DetectionRequests, ask_actions
from biteask.calibration import gather_detections, resolve_targets
from biteask.foods import Dish, FoodCatalog, PlateImage
from biteask.metrics import Confusion
from biteask.outputs import NO_TOKEN, BoolArray, FloatArray, IntArray, OutputArrays, Vocabulary
from biteask.rules import QueryRule, TimestepFeatures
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
#: Instances per m1 request batch in the simulation (bounds memory at any scale).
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
) -> SplitSamples:
    """Ask the backend for T·N_batch trials of m1 and m2 on every instance of ``dishes``.

    With ``blocks > 1`` it asks for ``blocks`` times as many trials (fresh
    answers for each of several rules); :func:`split_trial_blocks` cuts them.
    """
    if blocks < 1:
        raise ValueError(f"blocks must be >= 1, got {blocks}")
    instances, layout = dish_layout(dishes)
    n, trials = len(instances), settings.n_trials * blocks
    # m1 answers with one ranked list per item on the plate; only the one that
    # stands for the target is kept, so ask in chunks to bound memory.
    resolved = [
        resolve_instance_outputs(
            backend.detect_foods(DetectionRequests(chunk, "simulation", trials), label_vocabulary),
            chunk,
            label_vocabulary,
            rng,
        )
        for chunk in (
            instances[start : start + DETECTION_CHUNK] for start in range(0, n, DETECTION_CHUNK)
        )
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
    samples: SplitSamples,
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
    stages = [
        Stage("m1", rules["m1"], samples.m1_features),
        Stage(
            "m2",
            rules["m2"],
            samples.m2_features,
            samples.m2_on_truth_features,
        ),
    ]
    m1, m2 = simulate_stages(
        samples.layout, stages, workload_model, split, max_timesteps, "end_to_end"
    )
    return m1, m2


def _at(
    features: ModuleFeatures, rule: QueryRule, at: tuple[IntArray, IntArray]
) -> tuple[TimestepFeatures, BoolArray]:
    return features.features.take(at), features.correct_for(rule)[at]


def simulate_stages(
    layout: IntArray,
    stages: Sequence[Stage],
    workload_model: WorkloadModel,
    split: str,
    max_timesteps: int,
    mode: str,
) -> list[DecisionTable]:
    """The simulation engine: every dish in lockstep, item by item, timestep by timestep.

    At each timestep the stages decide in order; the item succeeds when every
    stage asked or was right, else it is retried, up to ``max_timesteps``.
    All questions of a dish share one workload session.
    """
    n_dishes, width = layout.shape
    tracker = workload_model.tracker(n_dishes)
    clock = np.zeros(n_dishes, dtype=np.int64)
    columns: list[dict[str, list[np.ndarray]]] = [{} for _ in stages]
    quantities: list[dict[str, list[FloatArray]]] = [{} for _ in stages]
    for p in range(width):
        lanes = np.flatnonzero(layout[:, p] >= 0)
        for t in range(max_timesteps):
            if lanes.size == 0:
                break
            inst = layout[lanes, p]
            at = (inst, np.full_like(inst, t))
            done = np.ones(lanes.size, dtype=bool)
            asked_before = np.zeros(lanes.size, dtype=bool)
            for k, stage in enumerate(stages):
                feats, correct = _at(stage.features, stage.rule, at)
                if stage.after_query is not None:
                    told, told_correct = _at(stage.after_query, stage.rule, at)
                    feats = _select(asked_before, told, feats)
                    correct = np.where(asked_before, told_correct, correct)
                query_type = QUERY_TYPE_OF_MODULE[stage.module]
                w = tracker.predict(lanes, query_type)
                verdicts = stage.rule.decide_many(feats, w)
                tracker.observe(lanes, query_type, verdicts.queried)
                answer = feats.majority_id if stage.rule.uses_batch else feats.top_id
                for key, value in (
                    ("dish", lanes),
                    ("position", np.full_like(lanes, p)),
                    ("instance", inst),
                    ("timestep", np.full_like(lanes, t + 1)),
                    ("clock", clock[lanes]),
                    ("queried", verdicts.queried),
                    ("correct", correct),
                    ("workload", w),
                    ("answer", answer),
                ):
                    columns[k].setdefault(key, []).append(value)
                for key, value in verdicts.quantities.items():
                    quantities[k].setdefault(key, []).append(value)
                done &= verdicts.queried | correct
                asked_before = verdicts.queried
            tracker.tick(lanes)
            clock[lanes] += 1
            lanes = lanes[~done]
    return [
        _table(stage, cols, quants, split, mode)
        for stage, cols, quants in zip(stages, columns, quantities, strict=True)
    ]


def _table(
    stage: Stage,
    parts: dict[str, list[np.ndarray]],
    quantity_parts: dict[str, list[FloatArray]],
    split: str,
    mode: str,
) -> DecisionTable:
    cols = {
        k: np.concatenate(parts[k]) if parts.get(k) else np.zeros(0, dtype=np.int64)
        for k in DECISION_COLUMNS
    }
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
        quantities={k: np.concatenate(v)[order] for k, v in quantity_parts.items()},
    )


def _select(
    mask: BoolArray, when_true: TimestepFeatures, when_false: TimestepFeatures
) -> TimestepFeatures:
    """Elementwise choice between two feature sets."""
    names = (
        "c_star",
        "c_bar_star",
        "s_top",
        "sigma_top",
        "s_second",
        "sigma_second",
        "top_id",
        "majority_id",
    )
    return TimestepFeatures(
        *(np.where(mask, getattr(when_true, n), getattr(when_false, n)) for n in names)
    )
