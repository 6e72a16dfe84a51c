"""What one stage of the engine sees at a timestep, and what only the engine knows.

A rule sees :class:`~biteask.rules.TimestepFeatures` with the item's history
(attempt, failures, asked, upstream asked). The engine keeps to itself the
correctness of each answer and the truth (its rank and confidence among the
first trial's candidates), and computes from what a rule returned whatever
needs the truth: the coverage of a prediction set, and, for a rule that
learns as the meal goes, the model's confidence in the person's answer.
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np

from biteask.outputs import BoolArray, FloatArray, IntArray
from biteask.protocol.answer_memory import NO_FOOD, NOT_ASKED, FoodMemory
from biteask.protocol.samples import ModuleFeatures
from biteask.rules import TimestepFeatures
from biteask.rules.base import PredictionSet
from biteask.rules.history import HistoryArrays


@dataclass(frozen=True)
class Gathered:
    """A stage's lanes at one timestep: the rule's features and the engine's truth."""

    features: TimestepFeatures
    correct_single: BoolArray
    correct_majority: BoolArray
    truth_rank: IntArray | None = None
    truth_confidence: FloatArray | None = None
    #: The true token per lane (what a person asked answers), where the features know it.
    truth: IntArray | None = None

    def part(self, lo: int, hi: int) -> Gathered:
        """Lanes ``lo`` … ``hi − 1`` (views, no copies)."""
        return Gathered(
            self.features.map(lambda array: array[lo:hi]),
            self.correct_single[lo:hi],
            self.correct_majority[lo:hi],
            None if self.truth_rank is None else self.truth_rank[lo:hi],
            None if self.truth_confidence is None else self.truth_confidence[lo:hi],
            None if self.truth is None else self.truth[lo:hi],
        )

    def correct(self, uses_batch: bool) -> BoolArray:
        """Whether the module is right: the batch's majority for batch rules, else trial 0."""
        return self.correct_majority if uses_batch else self.correct_single

    def answer_confidence(self, queried: BoolArray) -> FloatArray:
        """Per lane, the model's first-trial confidence in the person's answer (NaN if not asked).

        A person asked gives the truth, so this is the truth's confidence where
        ``queried``: what a rule that learns from answers may know, and only then.
        """
        if self.truth_confidence is None:
            return np.full(queried.shape, np.nan)
        return np.where(queried, self.truth_confidence, np.nan)

    def coverage(self, prediction_set: PredictionSet | None) -> FloatArray | None:
        """Per lane, 1.0 where the rule's prediction set holds the truth (NaN: truth unknown)."""
        if prediction_set is None:
            return None
        n = len(self.correct_single)
        if self.truth_rank is None:
            return np.full(n, np.nan)
        members = prediction_set.members
        if members.shape[-1] == 0:
            return prediction_set.others.astype(np.float64)
        rank = np.maximum(self.truth_rank, 0)
        held = np.where(self.truth_rank >= 0, members[np.arange(n), rank], prediction_set.others)
        return held.astype(np.float64)


def gather(
    source: ModuleFeatures,
    told: ModuleFeatures | None,
    inst: IntArray,
    t: int,
    informed: BoolArray,
    past: HistoryArrays,
) -> Gathered:
    """What a stage has of instances ``inst`` at timestep ``t`` (0-based).

    Where the previous stage's label is the person's (``informed``: it asked, or
    its answer was remembered), the stage sees ``told``'s features (for m2: its
    answers about the true label); its features carry
    the items' history ``past``.
    """
    at = (inst, np.full_like(inst, t))
    got = _take(source, at)
    if told is None:
        return replace(got, features=got.features.with_history(past))
    after = _take(told, at)
    return Gathered(
        after.features.select(informed, got.features).with_history(past),
        np.where(informed, after.correct_single, got.correct_single),
        np.where(informed, after.correct_majority, got.correct_majority),
        _either(informed, after.truth_rank, got.truth_rank),
        _either(informed, after.truth_confidence, got.truth_confidence),
        _either(informed, after.truth, got.truth),
    )


def history(t: int, asked: BoolArray, upstream_asked: BoolArray, meal: IntArray) -> HistoryArrays:
    """The item's history at timestep ``t`` (0-based): attempt t + 1 after t failures.

    Offline an item is retried only after a failed attempt, so every earlier
    attempt of it failed.
    """
    n = meal.size
    return HistoryArrays(
        np.full(n, t + 1, dtype=np.int64),
        np.full(n, t, dtype=np.int64),
        asked,
        upstream_asked,
        meal,
    )


def meal_features(
    memory: FoodMemory,
    k: int,
    got: Gathered,
    at: tuple[IntArray, IntArray],
    answer: IntArray,
) -> tuple[TimestepFeatures, BoolArray | None]:
    """Stage ``k``'s features with what the meal taught of each item's believed food.

    ``at`` holds the lanes (the meals) and their believed food; ``answer``
    what the stage acts on per lane (the batch's majority for a batch rule,
    else the first trial's top answer). The stage that names the food
    (``memory.names(k)``: m1) first writes that answer there. Without such a
    stage (m2 run alone) the food is unknown and the meal teaches nothing by
    food. Also, for a stage told the food, whether the person's earlier
    answer about it is right for this item (the engine's truth; else None).
    """
    lanes, food = at
    names_food = memory.names(k)
    if names_food:
        food[:] = answer
    failures, told = memory.recall(k, lanes, food)
    feats = got.features.with_values(food_failures=failures, food_asked=told != NOT_ASKED)
    right = None if names_food or got.truth is None else told == got.truth
    return feats, right


def true_tokens(source: ModuleFeatures, inst: IntArray) -> IntArray:
    """The true token of each instance (what a person asked answers; NO_FOOD: not known)."""
    if source.truth is None:
        return np.full(inst.size, NO_FOOD, dtype=np.int64)
    truth: IntArray = source.truth[inst]
    return truth


def _take(source: ModuleFeatures, at: tuple[IntArray, IntArray]) -> Gathered:
    return Gathered(
        source.features.take(at),
        source.correct_single[at],
        source.correct_majority[at],
        None if source.truth_rank is None else source.truth_rank[at],
        None if source.truth_confidence is None else source.truth_confidence[at],
        None if source.truth is None else source.truth[at[0]],
    )


def _either(
    mask: BoolArray, mine: np.ndarray | None, theirs: np.ndarray | None
) -> np.ndarray | None:
    if mine is None or theirs is None:
        return None
    result: np.ndarray = np.where(mask, mine, theirs)
    return result
