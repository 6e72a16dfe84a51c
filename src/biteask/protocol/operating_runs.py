"""The runs of the operating phase: every rung of a rule's ladder, or the rule steered.

A :class:`RunSet` gathers runs on one set of features (the rungs of some
(scope, rule) pairs, each run with its knob fixed; or one steered run per
pair) and simulates them, one engine pass per module and one end to end,
giving each run's :class:`~biteask.operating.ltt.KnobCounts`. The phase
(:mod:`biteask.protocol.operating`) decides what runs on which features.
"""

from __future__ import annotations

from collections.abc import Iterator, Mapping, Sequence
from dataclasses import replace
from typing import TYPE_CHECKING, Protocol

import numpy as np

from biteask.foods import Dish
from biteask.metrics import Confusion, EndToEndOutcome
from biteask.operating.ladder import KnobLadder
from biteask.operating.ltt import KnobCounts
from biteask.operating.steered import Position, Steering, steered
from biteask.protocol.simulation import SplitFeatures, Stage, end_to_end_stages
from biteask.rules import Rule
from biteask.spec import END_TO_END, Mode, Scope, Split

if TYPE_CHECKING:  # the run reads the phase, which reads this module
    from biteask.protocol.runner import ProtocolRun

__all__ = ["Fitted", "RunKey", "RunSet", "add_counts", "rounds_of", "rows_of"]

#: What a run is: its rule, its kind ("rung", "adaptive", "budget") and its rung (or None).
RunKey = tuple[str, str, int | None]


class Fitted(Protocol):
    """Where a run set gets rules fitted at a knob value (once per protocol run)."""

    run: ProtocolRun

    def rules(self, scope: Scope, rule: str, value: float) -> Mapping[str, Rule]:
        """``rule`` at ``value``, fitted, per module of ``scope``."""


class RunSet:
    """Runs on one set of features, simulated together (see the module docstring)."""

    def __init__(self, fitted: Fitted, features: dict[str, SplitFeatures]) -> None:
        self.fitted, self.features = fitted, features
        first = next(iter(features.values()))
        self.n_items = int(np.count_nonzero(first.layout >= 0))
        self.n_meals = int(first.layout.shape[0])
        self.module_runs: dict[str, list[list[Stage]]] = {}
        self.module_keys: dict[str, list[RunKey]] = {}
        self.e2e_runs: list[list[Stage]] = []
        self.e2e_keys: list[RunKey] = []
        #: (scope, rule, kind) → the steering of each steered run (its meals' questions).
        self.steerings: dict[tuple[Scope, str, str], Steering] = {}

    def rungs(self, scope: Scope, rule: str, ladder: KnobLadder) -> None:
        """One run per rung (key ``(rule, "rung", i)``)."""
        for i, value in enumerate(ladder.values):
            self._add(scope, (rule, "rung", i), self.fitted.rules(scope, rule, value))

    def steered(
        self,
        scope: Scope,
        rule: str,
        kind: str,
        ladder: KnobLadder,
        source: Position,
        budget: float | None = None,
    ) -> None:
        """One run of the rule steered by ``source`` (key ``(rule, kind, None)``).

        The rung is drawn at every decision: a controller's climb after a
        failure reaches the item's own retry.
        """
        steering = Steering(ladder, source, per_decision=True, budget=budget)
        self.steerings[(scope, rule, kind)] = steering
        per_value = [self.fitted.rules(scope, rule, v) for v in ladder.values]
        made = {
            name: steered([rules[name] for rules in per_value], steering, leader=k == 0)
            for k, name in enumerate(per_value[0])
        }
        self._add(scope, (rule, kind, None), made)

    def _add(self, scope: Scope, key: RunKey, rules: Mapping[str, Rule]) -> None:
        rule = key[0]
        if scope.end_to_end:
            self.e2e_runs.append(end_to_end_stages(self.features[rule], dict(rules)))
            self.e2e_keys.append(key)
            return
        (module_rule,) = rules.values()
        module = next(m for m in self.fitted.run.modules if m.name == scope.name)
        stage = Stage(module, module_rule, self.features[rule].features(module.name))
        self.module_runs.setdefault(scope.name, []).append([stage])
        self.module_keys.setdefault(scope.name, []).append(key)

    def simulate(self, split: Split) -> Iterator[tuple[Scope, RunKey, KnobCounts]]:
        """Every run's counts (each module's runs in one pass, end to end's in another)."""
        run, n_items = self.fitted.run, self.n_items
        for name, runs in self.module_runs.items():
            outcomes = run.simulate(self.features, runs, split, Mode.MODULE, False)
            for key, outcome in zip(self.module_keys[name], outcomes, strict=True):
                yield Scope.of(name), key, _module_counts(outcome.confusions[0], n_items)
        if self.e2e_runs:
            outcomes = run.simulate(self.features, self.e2e_runs, split, Mode.END_TO_END, False)
            for key, outcome in zip(self.e2e_keys, outcomes, strict=True):
                yield END_TO_END, key, _e2e_counts(outcome.end_to_end, n_items)

    def meal_questions(self, scope: Scope, rule: str, kind: str) -> list[int]:
        """Questions each meal of a steered run asked (every meal, asked or not)."""
        asked = self.steerings[(scope, rule, kind)].asked_in_meal
        # Every meal decides at least once, so every meal is counted (ids are lanes).
        return [asked[meal] for meal in sorted(asked)]


def rows_of(features: dict[str, SplitFeatures], rows: slice) -> dict[str, SplitFeatures]:
    """The features of dishes ``rows`` only (the same arrays; shared objects stay shared)."""
    made: dict[int, SplitFeatures] = {}
    for f in features.values():
        if id(f) not in made:
            made[id(f)] = replace(f, layout=f.layout[rows])
    return {name: made[id(f)] for name, f in features.items()}


def rounds_of(dishes: Sequence[Dish], count: int, tag: str) -> list[list[Dish]]:
    """``count`` rounds of ``dishes``, every plate image renamed ``image@TAGr`` (fresh draws)."""
    return [
        [
            replace(
                dish,
                images=tuple(
                    replace(image, image_id=f"{image.image_id}@{tag}{r}") for image in dish.images
                ),
            )
            for dish in dishes
        ]
        for r in range(count)
    ]


def _module_counts(confusion: Confusion, items: int) -> KnobCounts:
    return KnobCounts(items, confusion.n, confusion.fn, float(confusion.n_queries))


def _e2e_counts(outcome: EndToEndOutcome, items: int) -> KnobCounts:
    return KnobCounts(
        items, outcome.timesteps, outcome.timesteps - outcome.successes, float(outcome.questions)
    )


def add_counts(a: KnobCounts | None, b: KnobCounts) -> KnobCounts:
    """The counts of two disjoint sets of items together (``a`` None: ``b``)."""
    if a is None:
        return b
    return KnobCounts(
        a.items + b.items,
        a.decisions + b.decisions,
        a.failures + b.failures,
        a.questions + b.questions,
    )
