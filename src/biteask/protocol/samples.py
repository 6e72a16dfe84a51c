"""The samples the offline simulation runs on, and the features rules read of them.

:class:`SplitSamples` holds every model answer of a split (m1, m2 on m1's
labels, m2 on the true labels) as arrays; :class:`SplitFeatures` holds only the
per-timestep features the engine reads, far smaller, so a study can keep
those and drop the answers.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import cached_property

import numpy as np

from biteask.errors import BiteaskInputError
from biteask.foods import Dish, PlateImage
from biteask.outputs import BoolArray, FloatArray, IntArray, OutputArrays, Vocabulary
from biteask.rules import QueryRule, TimestepFeatures
from biteask.rules.base import tags_of
from biteask.spec import M1, Module, module_named


@dataclass(frozen=True)
class SimulationSettings:
    """T (timesteps per item) and N_batch (trials per timestep for batch rules)."""

    max_timesteps: int = 5
    n_batch: int = 10

    def __post_init__(self) -> None:
        if self.max_timesteps < 1:
            raise BiteaskInputError(
                "--max-timesteps", f"T (max timesteps) must be >= 1, got {self.max_timesteps}"
            )
        if self.n_batch < 1:
            raise BiteaskInputError("--n-batch", f"N_batch must be >= 1, got {self.n_batch}")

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
    """Per-instance, per-timestep features and correctness, ``(n_instances, T)``.

    ``features`` is what a rule may see. The rest is the engine's own, never a
    rule's: correctness, and (where conformal rules run) ``truth_rank``, the
    rank of the truth among the first trial's candidates (-1: not one), and
    ``truth_confidence``, the first trial's confidence in it (0 if not one);
    ``truth``, the true token per instance (what a person asked answers).
    """

    features: TimestepFeatures
    correct_single: BoolArray
    correct_majority: BoolArray
    vocabulary: Vocabulary
    truth_rank: IntArray | None = None
    truth_confidence: FloatArray | None = None
    truth: IntArray | None = None

    @classmethod
    def from_samples(cls, samples: ModuleSamples) -> ModuleFeatures:
        """Features of every timestep's batch."""
        features = TimestepFeatures.from_batch(samples.batches())
        n_batch = samples.settings.n_batch
        correct_single = samples.correct[:, ::n_batch]
        correct_majority = features.majority_id == samples.truth[:, None]
        vocabulary = samples.outputs.vocabulary
        return cls(features, correct_single, correct_majority, vocabulary, truth=samples.truth)

    def correct_for(self, rule: QueryRule) -> BoolArray:
        """Correctness as the rule sees it: majority token for batch rules, else trial 0."""
        return self.correct_majority if tags_of(rule).uses_batch else self.correct_single

    def compact(self) -> ModuleFeatures:
        """The same features in arrays of their own.

        Some arrays are views into the raw outputs (the top token of trial 0,
        trial-0 correctness); copying them lets the outputs be freed.
        """
        return ModuleFeatures(
            TimestepFeatures(*(_own(getattr(self.features, n)) for n in FEATURE_NAMES)),
            _own(self.correct_single),
            _own(self.correct_majority),
            self.vocabulary,
            None if self.truth_rank is None else _own(self.truth_rank),
            None if self.truth_confidence is None else _own(self.truth_confidence),
            None if self.truth is None else _own(self.truth),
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

    def features(self, module: Module | str) -> ModuleFeatures:
        """The features of ``module`` (m2: asked about m1's labels)."""
        return self.m1_features if module_named(module) is M1 else self.m2_features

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

    def features(self, module: Module | str) -> ModuleFeatures:
        """The features of ``module`` (m2: asked about m1's labels)."""
        return self.m1 if module_named(module) is M1 else self.m2


#: The arrays of :class:`TimestepFeatures`, in order.
FEATURE_NAMES = (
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
