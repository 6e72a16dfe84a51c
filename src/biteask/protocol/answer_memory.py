"""Learning from answers (beyond the paper): a person's answer is remembered for the meal.

In the offline simulation a meal is one dish (one workload session) of one
run. A question is the pair (module, item): "is this the strawberry?" about
the item, "skewer, scoop or twirl?" about it. An item comes back after a
silent wrong answer (end to end: m1 asked, m2 acted and was wrong), and then
a rule may ask the same question again: a **repeat question**.

With memory (``--memory``, any rule) the answer is retrieved instead: the
module does not ask and is right (it uses the person's answer). That the
remembered answer makes the module right is *our assumption* in the
simulator; judge memory there by the repeat-question rate only. The lookup is
by the item itself, the simulator's exact image; a live session would also
look up a similar image by item position, which the simulator has no use for.

Without memory the repeats are counted, so a study gives the repeat-question
rate with and without it.

**What the meal teaches, by food** (:class:`FoodMemory`): the outcomes of
earlier items, keyed by the food the robot believed each was (m1's answer,
or the person's label; never the truth). Every rule sees them as
``food_failures`` and ``food_asked``, memory or not; with memory
:func:`meal_verdicts` changes any rule's verdicts: a food that failed at an
earlier item is asked about, and m2 uses the person's earlier action for the
same food at an item's first attempt. The paper's dishes hold each food
once (a dishes file may not list a food twice), so offline these fire only
where m1 names a food of an earlier item, mostly wrongly.
"""

from __future__ import annotations

from dataclasses import replace

import numpy as np

from biteask.metrics import FirstStep
from biteask.outputs import BoolArray, IntArray
from biteask.rules.base import TimestepFeatures, Verdicts


class AnswerMemory:
    """Which (run, instance) each stage has already asked about, and the repeats counted."""

    def __init__(self, n_stages: int, n_runs: int, n_instances: int, enabled: bool) -> None:
        self.enabled = enabled
        self.n_runs = n_runs
        self.asked = np.zeros((n_stages, n_runs, max(n_instances, 1)), dtype=bool)
        self.repeats = np.zeros((n_stages, n_runs), dtype=np.int64)

    def recall(self, stage: int, runs: IntArray, instances: IntArray) -> BoolArray:
        """Per lane: whether this stage's question about the item was answered before."""
        result: BoolArray = self.asked[stage, runs, instances]
        return result

    def note(self, stage: int, runs: IntArray, instances: IntArray, queried: BoolArray) -> None:
        """Record this step's questions; a question asked before is a repeat."""
        again = queried & self.asked[stage, runs, instances]
        self.repeats[stage] += np.bincount(runs[again], minlength=self.n_runs)
        self.asked[stage, runs[queried], instances[queried]] = True

    def repeats_of(self, run: int) -> tuple[int, ...]:
        """The repeat questions of one run, per stage."""
        return tuple(int(x) for x in self.repeats[:, run])

    def with_repeats(self, firsts: list[tuple[FirstStep, ...]]) -> list[tuple[FirstStep, ...]]:
        """Each run's first steps with its repeats (per stage, then all stages together)."""
        out = []
        for r, per_run in enumerate(firsts):
            counts = self.repeats_of(r)
            stages = [replace(f, repeats=n) for f, n in zip(per_run[:-1], counts, strict=True)]
            out.append((*stages, replace(per_run[-1], repeats=sum(counts))))
        return out


#: Room for food ids in a key of :class:`FoodMemory`: ``meal · FOOD_SPAN + food``.
FOOD_SPAN = 1 << 24
#: A food key that names no food (the module named nothing): never stored, never found.
NO_FOOD = -1
#: What :meth:`FoodMemory.recall` gives where the person was not asked about the food.
NOT_ASKED = -2


class _Book:
    """A sparse map of int keys to int values (sorted keys), merged one item position at a time."""

    def __init__(self) -> None:
        self.keys: IntArray = np.empty(0, dtype=np.int64)
        self.values: IntArray = np.empty(0, dtype=np.int64)
        self.pending: list[tuple[IntArray, IntArray]] = []

    def get(self, keys: IntArray, default: int) -> IntArray:
        """The value of every key (``default`` where it has none)."""
        if self.keys.size == 0:
            return np.full(keys.shape, default, dtype=np.int64)
        at = np.minimum(np.searchsorted(self.keys, keys), self.keys.size - 1)
        found: IntArray = np.where(self.keys[at] == keys, self.values[at], default)
        return found

    def later(self, keys: IntArray, values: IntArray) -> None:
        """Keep ``values`` for ``keys`` at the next :meth:`merge` (keys < 0 are dropped)."""
        kept = keys >= 0
        self.pending.append((keys[kept], values[kept]))

    def merge(self, add: bool) -> None:
        """Take in what was kept: summed into the values (``add``), else the latest replaces."""
        if not self.pending:
            return
        keys = np.concatenate([self.keys, *(k for k, _ in self.pending)])
        values = np.concatenate([self.values, *(v for _, v in self.pending)])
        self.pending = []
        if add:
            self.keys, inverse = np.unique(keys, return_inverse=True)
            self.values = np.zeros(self.keys.size, dtype=np.int64)
            np.add.at(self.values, inverse, values)
        else:
            # The first of the reversed keys is the latest answer.
            self.keys, first = np.unique(keys[::-1], return_index=True)
            self.values = values[::-1][first]


class FoodMemory:
    """What each meal taught about each food, from the items before the one at hand.

    The food is the one the robot believes an item is: the first module's
    answer, or the person's label where it asked (never the truth unless a
    person said it). A meal is a lane of the engine (one dish of one run).
    What an item teaches is taken in when its item position is done
    (:meth:`next_item`), so an item's own attempts never count for it: those
    are its ``failures`` and ``asked``.
    """

    def __init__(self, n_stages: int, first_names_food: bool = True) -> None:
        self.failed = _Book()
        self.answers = [_Book() for _ in range(n_stages)]
        self.first_names_food = first_names_food

    def names(self, stage: int) -> bool:
        """Whether ``stage`` names the food (the first, if it sees only the image: m1).

        Without such a stage (m2 run alone) every food is unknown: nothing is learned.
        """
        return stage == 0 and self.first_names_food

    @staticmethod
    def keys(meals: IntArray, foods: IntArray) -> IntArray:
        """The key of each (meal, food); NO_FOOD where the food is unknown."""
        keys: IntArray = np.where(foods >= 0, meals * FOOD_SPAN + foods, NO_FOOD)
        return keys

    def recall(self, stage: int, meals: IntArray, foods: IntArray) -> tuple[IntArray, IntArray]:
        """Per lane: the food's failed attempts so far, and the person's answer to this
        stage about it (NOT_ASKED: none; NO_FOOD: asked, the answer unknown to the engine)."""
        keys = self.keys(meals, foods)
        return self.failed.get(keys, 0), self.answers[stage].get(keys, NOT_ASKED)

    def note_answers(
        self, stage: int, meals: IntArray, foods: IntArray, queried: BoolArray, answers: IntArray
    ) -> None:
        """The person's answers to ``stage`` where it asked (taken in at the next item)."""
        self.answers[stage].later(self.keys(meals, foods)[queried], answers[queried])

    def note_failures(self, meals: IntArray, foods: IntArray) -> None:
        """One failed attempt at each lane's item, believed to be its food."""
        self.failed.later(self.keys(meals, foods), np.ones(meals.size, dtype=np.int64))

    def next_item(self) -> None:
        """The item position is done: what it taught counts from the next item on."""
        self.failed.merge(add=True)
        for book in self.answers:
            book.merge(add=False)


def meal_verdicts(
    features: TimestepFeatures,
    verdicts: Verdicts,
    correct: BoolArray,
    recalled_right: BoolArray | None,
) -> tuple[Verdicts, BoolArray]:
    """With memory, what the meal taught changes the rule's verdicts (any rule).

    * Where the believed food failed at an earlier item of the meal
      (``food_failures`` ≥ 1), the module asks.
    * Else, at an item's first attempt, where the person answered this module
      about the same food at an earlier item (``food_asked``), that answer is
      used: the module does not ask, and is right iff the answer fits this
      item too (``recalled_right``, the engine's). Only a module told the food
      (m2: "skewer the strawberry") reuses an answer: the first module's
      question *is* which food the item is, which an earlier item's label does
      not say (``recalled_right`` None).
    """
    if features.food_failures is None or features.food_asked is None:
        raise ValueError("meal memory needs the features' food_failures and food_asked")
    failed = features.food_failures > 0
    reuse = np.zeros(failed.shape, dtype=bool)
    if recalled_right is not None and features.failures is not None:
        reuse = features.food_asked & ~failed & (features.failures == 0)
    queried: BoolArray = (verdicts.queried | failed) & ~reuse
    right = correct if recalled_right is None else np.where(reuse, recalled_right, correct)
    quantities = {
        **verdicts.quantities,
        "food_failed": failed.astype(np.float64),
        "food_recalled": reuse.astype(np.float64),
    }
    return Verdicts(queried, quantities, verdicts.prediction_set), right
