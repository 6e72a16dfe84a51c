"""The samples the offline simulation runs on, and the features rules read of them.

:class:`SplitSamples` holds every model answer of a split (per module of the
pipeline: told its upstream's answer, and told the upstream's truth) as
arrays; :class:`SplitFeatures` holds only the
per-timestep features the engine reads, far smaller, so a study can keep
those and drop the answers.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import cached_property
from typing import TYPE_CHECKING

import numpy as np

from biteask.errors import BiteaskInputError
from biteask.foods import Dish, PlateImage
from biteask.outputs import BoolArray, FloatArray, IntArray, OutputArrays, Vocabulary
from biteask.rules import QueryRule, TimestepFeatures
from biteask.rules.base import tags_of
from biteask.spec import Module, module_named

if TYPE_CHECKING:
    from biteask.protocol.fork_reports import ForkDraws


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
    """Everything the simulation needs for one split: instances, layout, samples.

    ``told[k]`` holds module k's answers when told its upstream's answer of
    the same trial (m1: its own; m2: told m1's label; a later module: told the
    answer its upstream gave about the true upstream input, see
    :func:`~biteask.protocol.collection.collect_split_samples`); ``on_truth[k]`` its
    answers when told the upstream's truth, what it hears after the upstream
    module asked (None for the first module).
    """

    instances: tuple[PlateImage, ...]
    dishes: tuple[Dish, ...]
    #: ``layout[d, p]`` — instance index of item p of dish d, or -1.
    layout: IntArray
    modules: tuple[Module, ...]
    told: tuple[ModuleSamples, ...]
    on_truth: tuple[ModuleSamples | None, ...]
    vocabularies: tuple[Vocabulary, ...]

    def index(self, module: Module | str) -> int:
        """The position of ``module`` in the pipeline; ValueError names the known ones."""
        return self.modules.index(module_named(module, self.modules))

    def samples(self, module: Module | str) -> ModuleSamples:
        """``module``'s samples (told its upstream's answer)."""
        return self.told[self.index(module)]

    def vocabulary(self, module: Module | str) -> Vocabulary:
        """The vocabulary of ``module``'s answers."""
        return self.vocabularies[self.index(module)]

    @property
    def m1(self) -> ModuleSamples:
        """m1's samples."""
        return self.samples("m1")

    @property
    def m2(self) -> ModuleSamples:
        """m2's samples, asked about m1's labels."""
        return self.samples("m2")

    @property
    def m2_on_truth(self) -> ModuleSamples:
        """m2 asked about the ground-truth label (what it gets after an m1 query)."""
        found = self.on_truth[self.index("m2")]
        assert found is not None
        return found

    # Features are computed once per split and shared by every rule and ε.
    @cached_property
    def told_features(self) -> tuple[ModuleFeatures, ...]:
        """Per-timestep features of every module (told its upstream's answer)."""
        return tuple(ModuleFeatures.from_samples(m) for m in self.told)

    @cached_property
    def on_truth_features(self) -> tuple[ModuleFeatures | None, ...]:
        """Per-timestep features of every module told its upstream's truth."""
        return tuple(None if m is None else ModuleFeatures.from_samples(m) for m in self.on_truth)

    def features(self, module: Module | str) -> ModuleFeatures:
        """The features of ``module`` (told its upstream's answer)."""
        return self.told_features[self.index(module)]

    def simulation_features(self) -> SplitFeatures:
        """What the simulation reads of this split (compact: no view keeps raw outputs alive)."""
        return SplitFeatures(
            self.layout,
            len(self.instances),
            self.modules,
            tuple(f.compact() for f in self.told_features),
            tuple(None if f is None else f.compact() for f in self.on_truth_features),
        )


@dataclass(frozen=True)
class SplitFeatures:
    """What the simulation reads of a split: its layout and per-module features.

    Far smaller than :class:`SplitSamples` (``(n, T)`` arrays instead of
    ``(n, T·N_batch, k)`` outputs), so a study or a large run can keep this
    and drop the model answers. ``told`` and ``on_truth`` are per module, as
    in :class:`SplitSamples`.
    """

    #: ``layout[d, p]`` — instance index of item p of dish d, or -1.
    layout: IntArray
    n_instances: int
    modules: tuple[Module, ...]
    told: tuple[ModuleFeatures, ...]
    on_truth: tuple[ModuleFeatures | None, ...]
    #: ``(n, T)``: whether a right bite of the instance slips at that timestep (None: no
    #: execution table, never; :mod:`biteask.protocol.slips`). The engine's, never a rule's.
    slips: BoolArray | None = None
    #: The food-on-fork report's draws (None: no report table, no report;
    #: :mod:`biteask.protocol.fork_reports`). What a rule sees of them is ``fork_report``.
    fork: ForkDraws | None = None

    def index(self, module: Module | str) -> int:
        """The position of ``module`` in the pipeline; ValueError names the known ones."""
        return self.modules.index(module_named(module, self.modules))

    def features(self, module: Module | str) -> ModuleFeatures:
        """The features of ``module`` (told its upstream's answer)."""
        return self.told[self.index(module)]

    def after_query(self, module: Module | str) -> ModuleFeatures | None:
        """The features of ``module`` after its upstream asked (None: the first module)."""
        return self.on_truth[self.index(module)]

    @property
    def m1(self) -> ModuleFeatures:
        """m1's features."""
        return self.features("m1")

    @property
    def m2(self) -> ModuleFeatures:
        """m2's features, asked about m1's labels."""
        return self.features("m2")

    @property
    def m2_on_truth(self) -> ModuleFeatures:
        """m2's features asked about the true labels (what it gets after an m1 query)."""
        found = self.after_query("m2")
        assert found is not None
        return found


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
