"""A rule run at an operating point: one fitted rule per rung, a position, a coin per item.

:func:`steered` wraps the rules of one ladder (one fitted rule per knob
value, least asking first) into one rule the engine and the live session run
as any other. At each item's first attempt the *leading* module draws the
item's rung from the position (:meth:`KnobLadder.rungs`, the item's coin from
its decision draw) and holds it for the item's attempts; a module downstream
(m2, end to end) reads the same rung, so both modules of a bite run at one
value, as on the frontier. The position comes from a
:class:`~biteask.operating.controller.FixedPosition` (Learn-then-Test) or a
:class:`~biteask.operating.controller.KnobController` (adaptive), which the
engine tells every timestep's outcome (tag ``steered``; only the leader
passes it on, so a bite counts once).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field, replace
from typing import Any, Protocol

import numpy as np

from biteask.operating.ladder import KnobLadder, item_coins
from biteask.outputs import BoolArray, FloatArray, IntArray
from biteask.rules.base import Rule, TimestepFeatures, Verdicts, tags_of

__all__ = ["Position", "SteeredRule", "Steering", "steered"]


class Position(Protocol):
    """Where on the ladder a steered rule runs, and what it learns from outcomes."""

    position: float

    def observe(self, failed: BoolArray) -> None:
        """One timestep's outcomes of the decisions made at this position."""


@dataclass
class Steering:
    """What the modules of one steered run share: the position and each meal's current rung."""

    ladder: KnobLadder
    source: Position
    #: Draw a rung at every decision (True), not once per item: a controller's
    #: climb after a failure then reaches the item's own retry.
    per_decision: bool = False
    #: Questions a meal may ask (None: no cap); once spent, its modules act.
    budget: float | None = None
    rung_of_meal: dict[int, int] = field(default_factory=dict)
    #: Questions asked per meal (every module's), and those the rules wanted this
    #: timestep so far (before the cap: what a pacer steers).
    asked_in_meal: dict[int, int] = field(default_factory=dict)
    step_questions: int = 0
    #: Items begun this timestep (counted by the leading module).
    step_items: int = 0

    def allowed(self, meals: IntArray) -> BoolArray:
        """Which meals may still ask (all, without a budget)."""
        if self.budget is None:
            return np.ones(meals.size, dtype=bool)
        spent = np.array([self.asked_in_meal.get(m, 0) for m in meals.tolist()])
        allowed: BoolArray = spent < self.budget
        return allowed

    def note_questions(self, meals: IntArray, queried: BoolArray, wanted: BoolArray) -> None:
        """Count the questions ``meals`` asked and those the rule wanted (before the
        budget's cap)."""
        for meal in meals.tolist():
            self.asked_in_meal.setdefault(meal, 0)
        for meal in meals[queried].tolist():
            self.asked_in_meal[meal] += 1
        self.step_questions += int(wanted.sum())

    def draw_rungs(self, meals: IntArray, coins: FloatArray) -> None:
        """New items of ``meals``: their rungs at the current position."""
        rungs = self.ladder.rungs(self.source.position, coins)
        self.rung_of_meal.update(zip(meals.tolist(), rungs.tolist(), strict=True))

    def rungs(self, meals: IntArray) -> IntArray:
        """The rung of each meal's current item (the top rung where none was drawn)."""
        top = len(self.ladder.values) - 1
        return np.array([self.rung_of_meal.get(m, top) for m in meals.tolist()], dtype=np.int64)


class SteeredRule(Rule):
    """The rules of one ladder, each item at its rung (see the module docstring).

    Built by :func:`steered`, which makes one subclass per wrapped class so
    that ``uses_batch`` and ``uses_candidates`` are the wrapped rule's.
    """

    name = "steered"
    title = "STEERED"
    colour = "black"

    def __init__(self, rules: Sequence[Rule], steering: Steering, leader: bool) -> None:
        if len(rules) != len(steering.ladder.values):
            raise ValueError("a steered rule needs one fitted rule per rung of its ladder")
        self.rules = list(rules)
        self.steering = steering
        self.leader = leader
        tags = tags_of(self.rules[0])
        #: The keyword a one-call decision passes the knob under (None: one call per rung).
        self.elementwise: str | None = None
        if tags.knob_elementwise and tags.knob is not None:
            self.elementwise = tags.knob
        elif tags.epsilon_elementwise and getattr(self.rules[0], "epsilon", None) is not None:
            self.elementwise = "epsilon"

    def decide_many(self, features: TimestepFeatures, workload: FloatArray) -> Verdicts:
        """Each instance decided by its item's rung's rule, within the meal's budget."""
        verdicts = self._by_rung(features, workload)
        assert features.meal is not None
        queried = verdicts.queried & self.steering.allowed(features.meal)
        self.steering.note_questions(features.meal, queried, verdicts.queried)
        return Verdicts(queried, verdicts.quantities)

    def _by_rung(self, features: TimestepFeatures, workload: FloatArray) -> Verdicts:
        """Each instance decided by its item's rung's rule."""
        meals, attempt = features.meal, features.attempt
        if meals is None or attempt is None or features.draw is None:
            raise ValueError(
                "a steered rule reads the meal, the attempt and the draw of each decision"
            )
        if self.leader:
            self.steering.step_items += int(np.count_nonzero(attempt == 1))
        fresh = np.ones(attempt.shape, dtype=bool) if self.steering.per_decision else attempt == 1
        if self.leader and fresh.any():
            self.steering.draw_rungs(meals[fresh], item_coins(features.draw[fresh]))
        rungs = self.steering.rungs(meals)
        values = np.asarray(self.steering.ladder.values, dtype=np.float64)[rungs]
        keyword = self.elementwise
        if keyword is not None:
            # The rule reads its knob elementwise: one call, each instance at its rung's value
            # (the rungs' rules differ only in the knob: one calibration fits them all).
            one: Any = self.rules[0]
            part = one.decide_many(features, workload, **{keyword: values})
            return Verdicts(
                part.queried,
                {
                    **part.quantities,
                    "knob_value": values,
                    "position": np.full(rungs.size, float(self.steering.source.position)),
                },
            )
        n = rungs.size
        queried = np.zeros(n, dtype=bool)
        quantities: dict[str, FloatArray] = {}
        for rung in np.unique(rungs).tolist():
            at = np.flatnonzero(rungs == rung)
            part = self.rules[rung].decide_many(features.take(at), workload[at])
            queried[at] = part.queried
            for key, found in part.quantities.items():
                quantities.setdefault(key, np.full(n, np.nan))[at] = found
        quantities["knob_value"] = values
        quantities["position"] = np.full(n, float(self.steering.source.position))
        return Verdicts(queried, quantities)

    def observe(self, failed: BoolArray) -> None:
        """One timestep's outcomes (True: failed), passed on by the leading module only.

        A source that spends a budget (``spend``) is also told the items the
        timestep began and the questions its modules wanted.
        """
        if not self.leader:
            return
        self.steering.source.observe(failed)
        spend = getattr(self.steering.source, "spend", None)
        if spend is not None:
            spend(self.steering.step_items, self.steering.step_questions)
        self.steering.step_questions = self.steering.step_items = 0


_CLASSES: dict[type, type[SteeredRule]] = {}


def steered(rules: Sequence[Rule], steering: Steering, leader: bool = True) -> SteeredRule:
    """The rules of ``steering.ladder`` (fitted, one per rung) as one steered rule."""
    base = type(rules[0])
    cls = _CLASSES.get(base)
    if cls is None:
        tags = tags_of(base)
        # A rule that plans the bite is steered one module at a time (its own
        # decide_many); the engine plans no bite of a steered rule.
        if tags.oracle or tags.blame or tags.learns_online:
            raise ValueError(
                f"{base.name} cannot run at an operating point: it learns online or reads "
                "the truth through the engine"
            )
        own = replace(
            SteeredRule.tags,
            uses_batch=tags.uses_batch,
            uses_candidates=tags.uses_candidates,
            uses_draw=True,
            reference=tags.reference,
            steered=True,
        )
        cls = type(
            f"Steered{base.__name__}",
            (SteeredRule,),
            {"name": base.name, "title": base.title, "colour": base.colour, "tags": own},
        )
        _CLASSES[base] = cls
    return cls(rules, steering, leader)
