"""Operating points chosen without the test dishes: Learn-then-Test, the adaptive knob, a budget.

With ``ProtocolConfig.operating`` a run also carries out, after the paper's
protocol and on random streams of its own (so every other number is the same
bytes with and without it):

1. **Learn-then-Test** (:mod:`biteask.operating.ltt`) on ``calibration_rounds``
   fresh draws of the calibration dishes (stream ``[seed, 3]``): every rung of
   each rule's ladder is run there, and the least asking position certified
   at δ is chosen per scope and rule. No test item is read.
2. **Streams.** ``test``: ``stream_rounds`` draws of the test dishes in a row
   (stream ``[seed, 4]``), one person's stream of meals; ``holdout``: draws of
   the calibration dishes until ``holdout_items`` items (stream ``[seed, 5]``),
   the population LTT's guarantee speaks of. On each, every rung runs (the
   rule's own frontier on the same items, for comparison) and the adaptive
   controller runs from LTT's position, round after round, its state carried
   across the rounds; the meals of one round run side by side (on the
   holdout, those of :data:`HOLDOUT_SIDE_BY_SIDE` rounds). The steered
   rule draws a rung at every decision from the position then (so the climb
   after a failure reaches the item's retry). LTT's choice
   is read off the rungs' counts: with a coin per item its expected counts are
   exactly the weighted sum of its two rungs' (:mod:`biteask.operating.ladder`).

3. **A question budget** (``budget``, questions per meal), in every scope:
   each rule steered by a :class:`~biteask.operating.controller.BudgetPacer`
   from the position where the calibration draws asked ``budget`` questions
   per meal, and capped: a meal that has spent its budget asks no more.

Rules without a knob, the oracle's kin (they read the truth through the
engine) and rules that learn online are not run; a rule that plans the
whole bite runs per module only. The runs themselves are
:mod:`biteask.protocol.operating_runs`'.
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

from biteask.foods import Dish
from biteask.operating.controller import BudgetPacer, KnobController
from biteask.operating.ladder import KnobLadder
from biteask.operating.ltt import KnobCounts, LttChoice, choose
from biteask.operating.settings import OperatingSettings
from biteask.operating.steered import Position
from biteask.protocol.operating_runs import RunSet, add_counts, rounds_of, rows_of
from biteask.rules import Rule, tags_of
from biteask.spec import END_TO_END, HOLDOUT_SPLIT, Scope, Split

if TYPE_CHECKING:  # the run reads this module: a cycle at run time
    from biteask.protocol.config import ProtocolConfig
    from biteask.protocol.runner import ProtocolRun

__all__ = [
    "OPERATING_SPLITS",
    "OperatingOutcome",
    "OperatingResult",
    "ladder_of",
    "operable",
    "run_operating",
]

#: The seed-sequence words of LTT's calibration draw, the test stream and the holdout.
LTT_STREAM, TEST_STREAM, HOLDOUT_STREAM = 3, 4, 5
#: Rounds of the holdout that meet the adaptive controller side by side.
HOLDOUT_SIDE_BY_SIDE = 6
#: The splits an operating point is judged on.
OPERATING_SPLITS: tuple[str, ...] = (HOLDOUT_SPLIT, Split.TEST.value)


@dataclass(frozen=True)
class OperatingOutcome:
    """One rule at one operating point on one split's stream, per scope.

    ``position`` is where it ran (LTT) or ended (adaptive), ``start`` where it
    began; ``counts`` its expected (LTT) or realised (adaptive) counts over
    the ``rounds`` rounds; ``certified`` and ``p_value`` are LTT's.
    """

    method: str
    target: float
    start: float
    position: float
    knob_value: float
    counts: tuple[float, float, float, float]
    rounds: int
    certified: bool | None = None
    p_value: float | None = None
    shortfall_bound: float | None = None
    #: Updates of the adaptive controller that ended above the top rung.
    above_top: int = 0
    #: Questions each meal of the stream asked (a budget's outcome only).
    meal_questions: tuple[int, ...] = ()

    @property
    def sr(self) -> float:
        """Successful decisions over decisions."""
        _, decisions, failures, _ = self.counts
        return 1.0 - failures / decisions if decisions else 0.0

    @property
    def questions(self) -> float:
        """Questions per round (one round: the split's dishes once, as the frontier counts)."""
        return self.counts[3] / self.rounds


@dataclass
class OperatingResult:
    """What the operating phase found, per (scope, rule): LTT's choice, outcomes, rungs."""

    ltt: dict[tuple[Scope, str], LttChoice]
    #: (scope, rule, method, split) → the outcome.
    outcomes: dict[tuple[Scope, str, str, str], OperatingOutcome]
    #: (scope, rule, split) → each rung's counts on the split's stream, and its rounds.
    rungs: dict[tuple[Scope, str, str], tuple[tuple[KnobCounts, ...], int]]
    #: split → meals (dishes) in one round of its stream.
    meals_per_round: dict[str, int]


def ladder_of(config: ProtocolConfig, rule: str) -> KnobLadder | None:
    """``rule``'s ladder (None: it has no knob)."""
    knob = config.knob(rule)
    grid = [v for v in config.grid(rule) if v is not None]
    if knob is None or not grid:
        return None
    return KnobLadder.of(config.rule_classes[config.rules.index(rule)], knob, grid)


def operable(config: ProtocolConfig, rule: str, scope: Scope) -> bool:
    """Whether ``rule`` runs at an operating point in ``scope`` (see the module docstring)."""
    tags = tags_of(config.rule_classes[config.rules.index(rule)])
    if ladder_of(config, rule) is None or tags.oracle or tags.blame or tags.learns_online:
        return False
    return not (scope.end_to_end and tags.plans_bite)


def _scope(name: str) -> Scope:
    return END_TO_END if name == END_TO_END.name else Scope.of(name)


def _scopes(config: ProtocolConfig) -> list[Scope]:
    """Every scope of the run: each module, and end to end if it runs."""
    return [Scope.of(m.name) for m in config.modules] + ([END_TO_END] if config.end_to_end else [])


class _Phase:
    """The operating phase of one run (see the module docstring)."""

    def __init__(self, run: ProtocolRun, settings: OperatingSettings) -> None:
        self.run, self.settings = run, settings
        config = run.config
        self.fitted: dict[tuple[str, str, float], Rule] = {}
        scopes = _scopes(config)
        wanted = [(_scope(n), t) for n, t in settings.targets if _scope(n) in scopes]
        #: (scope, target SR, rule, ladder) of every rule aimed at a target.
        self.pairs = [
            (scope, target, rule, ladder)
            for scope, target in wanted
            for rule in config.rules
            if operable(config, rule, scope) and (ladder := ladder_of(config, rule)) is not None
        ]
        #: (scope, rule, ladder) run within the budget: every scope.
        self.budgeted = (
            [
                (scope, rule, ladder)
                for scope in scopes
                for rule in config.rules
                if operable(config, rule, scope) and (ladder := ladder_of(config, rule)) is not None
            ]
            if settings.budget is not None
            else []
        )
        #: Every (scope, rule) whose rungs run, and its ladder.
        self.ladders = {(scope, rule): ladder for scope, _, rule, ladder in self.pairs}
        self.ladders.update({(scope, rule): ladder for scope, rule, ladder in self.budgeted})

    def rules(self, scope: Scope, rule: str, value: float) -> Mapping[str, Rule]:
        """``rule`` at ``value``, fitted, per module of ``scope`` (fitted once per run)."""
        modules = (
            self.run.modules
            if scope.end_to_end
            else [m for m in self.run.modules if m.name == scope.name]
        )
        out: dict[str, Rule] = {}
        for m in modules:
            key = (m.name, rule, value)
            if key not in self.fitted:
                self.fitted[key] = self.run.rule(m, rule, value)
            out[m.name] = self.fitted[key]
        return out

    def carry_out(
        self, calibration_dishes: Sequence[Dish], test_dishes: Sequence[Dish]
    ) -> OperatingResult:
        """LTT on the calibration draws, then both streams (see the module docstring)."""
        seed, s = self.run.config.seed, self.settings
        timesteps = self.run.config.settings.max_timesteps
        tuning = rounds_of(calibration_dishes, s.calibration_rounds, "tune")
        self.tuned, _, _ = self.stream_counts(
            tuning, np.random.default_rng([seed, LTT_STREAM]), Split.CALIBRATION, {}, {}
        )
        self.tuning_meals = len(calibration_dishes) * s.calibration_rounds
        ltt = {
            (scope, rule): choose(
                self.tuned[(scope, rule)], target, timesteps, s.delta, s.mix_steps
            )
            for scope, target, rule, _ in self.pairs
        }
        result = OperatingResult(ltt, {}, {}, {})
        n_cal = sum(len(d.images) for d in calibration_dishes)
        if s.holdout_items > 0 and n_cal:
            rounds = math.ceil(s.holdout_items / n_cal)
            # The holdout stands for the population: its rounds meet the controller
            # HOLDOUT_SIDE_BY_SIDE at a time (a stream of fewer, larger steps).
            self.stream(result, HOLDOUT_SPLIT, calibration_dishes, rounds, HOLDOUT_STREAM)
        self.stream(result, Split.TEST.value, test_dishes, s.stream_rounds, TEST_STREAM)
        return result

    def stream_counts(
        self,
        rounds: Sequence[list[Dish]],
        rng: np.random.Generator,
        split: Split,
        sources: Mapping[tuple[Scope, str, str], Position],
        budgets: Mapping[tuple[Scope, str, str], float],
        side_by_side: int = 1,
    ) -> tuple[
        dict[tuple[Scope, str], list[KnobCounts]],
        dict[tuple[Scope, str, str], KnobCounts],
        dict[tuple[Scope, str, str], list[int]],
    ]:
        """Every rung's counts over ``rounds``; each steered run's, and its meals' questions.

        Every round is drawn at once; the rungs run over all of them in one
        pass (they learn nothing), each steered run (``sources``: (scope,
        rule, kind) → its position) ``side_by_side`` rounds at a time, in
        order, so that a controller meets the rounds in turn.
        """
        features = self.run.features([d for r in rounds for d in r], rng, draws=True)
        everything = RunSet(self, features)
        for (scope, rule), ladder in self.ladders.items():
            everything.rungs(scope, rule, ladder)
        rung_totals: dict[tuple[Scope, str], list[KnobCounts]] = {k: [] for k in self.ladders}
        for scope, (rule, _, _), counts in everything.simulate(split):
            rung_totals[(scope, rule)].append(counts)  # in rung order
        steered_totals: dict[tuple[Scope, str, str], KnobCounts] = {}
        meal_questions: dict[tuple[Scope, str, str], list[int]] = {k: [] for k in sources}
        first = 0
        for at in range(0, len(rounds) if sources else 0, side_by_side):
            size = sum(len(r) for r in rounds[at : at + side_by_side])
            some = RunSet(self, rows_of(features, slice(first, first + size)))
            first += size
            for (scope, rule, kind), source in sources.items():
                ladder = self.ladders[(scope, rule)]
                some.steered(scope, rule, kind, ladder, source, budgets.get((scope, rule, kind)))
            for scope, (rule, kind, _), counts in some.simulate(split):
                key = (scope, rule, kind)
                steered_totals[key] = add_counts(steered_totals.get(key), counts)
            for key in sources:
                meal_questions[key] += some.meal_questions(*key)
        return rung_totals, steered_totals, meal_questions

    def sources(
        self, result: OperatingResult, items_per_meal: float
    ) -> tuple[dict[tuple[Scope, str, str], Position], dict[tuple[Scope, str, str], float]]:
        """A fresh adaptive controller per target pair, a pacer per budgeted pair (the
        stream's meals hold ``items_per_meal`` items on average: their plates)."""
        s = self.settings
        sources: dict[tuple[Scope, str, str], Position] = {}
        if "adaptive" in s.methods:
            for scope, target, rule, ladder in self.pairs:
                start = result.ltt[(scope, rule)].position if s.start == "ltt" else ladder.top
                sources[(scope, rule, "adaptive")] = KnobController(
                    target, s.gamma, start, top=ladder.top
                )
        budgets: dict[tuple[Scope, str, str], float] = {}
        if s.budget is not None:
            for scope, rule, _ in self.budgeted:
                start = self.budget_start(scope, rule, s.budget)
                sources[(scope, rule, "budget")] = BudgetPacer(
                    s.budget, items_per_meal, s.gamma, start
                )
                budgets[(scope, rule, "budget")] = s.budget
        return sources, budgets

    def budget_start(self, scope: Scope, rule: str, budget: float) -> float:
        """Where the calibration draws asked ``budget`` questions per meal (linear between
        rungs; the top if none did, the bottom if every rung did)."""
        per_meal = [c.questions / self.tuning_meals for c in self.tuned[(scope, rule)]]
        for i in range(1, len(per_meal)):
            q0, q1 = per_meal[i - 1], per_meal[i]
            if q0 <= budget <= q1 and q1 > q0:
                return i - 1 + (budget - q0) / (q1 - q0)
        if per_meal and per_meal[0] >= budget:
            return 0.0
        return float(len(per_meal) - 1)

    def stream(
        self, result: OperatingResult, name: str, dishes: Sequence[Dish], count: int, word: int
    ) -> None:
        """One split's stream of ``count`` rounds of ``dishes`` (random stream [seed, word])."""
        s = self.settings
        sources, budgets = self.sources(
            result, sum(len(d.images) for d in dishes) / max(len(dishes), 1)
        )
        split = Split.TEST if name == Split.TEST.value else Split.CALIBRATION
        side_by_side = HOLDOUT_SIDE_BY_SIDE if name == HOLDOUT_SPLIT else 1
        rung_totals, steered_totals, meal_questions = self.stream_counts(
            rounds_of(dishes, count, name),
            np.random.default_rng([self.run.config.seed, word]),
            split,
            sources,
            budgets,
            side_by_side,
        )
        result.meals_per_round[name] = len(dishes)
        for (scope, rule), counts in rung_totals.items():
            result.rungs[(scope, rule, name)] = (tuple(counts), count)
        if "ltt" in s.methods:
            self.ltt_outcomes(result, name, count)
        for (scope, rule, kind), source in sources.items():
            start = (
                self.budget_start(scope, rule, s.budget)
                if isinstance(source, BudgetPacer) and s.budget is not None
                else source.position
            )
            result.outcomes[(scope, rule, kind, name)] = _steered_outcome(
                kind,
                source,
                self.ladders[(scope, rule)],
                steered_totals[(scope, rule, kind)],
                count,
                start,
                meal_questions[(scope, rule, kind)],
            )

    def ltt_outcomes(self, result: OperatingResult, name: str, count: int) -> None:
        """LTT's choices on split ``name``: each the weighted sum of its two rungs' counts."""
        for scope, target, rule, ladder in self.pairs:
            counts_of = result.rungs[(scope, rule, name)][0]
            choice = result.ltt[(scope, rule)]
            lower, weight = ladder.split(choice.position)
            upper = counts_of[min(lower + 1, len(counts_of) - 1)]
            result.outcomes[(scope, rule, "ltt", name)] = OperatingOutcome(
                "ltt",
                target,
                choice.position,
                choice.position,
                ladder.value_at(choice.position),
                counts_of[lower].mixed(upper, weight),
                count,
                certified=choice.certified,
                p_value=choice.p_value,
            )


def _steered_outcome(
    kind: str,
    source: Position,
    ladder: KnobLadder,
    counts: KnobCounts,
    rounds: int,
    start: float,
    meal_questions: Sequence[int],
) -> OperatingOutcome:
    """A steered run's outcome: the adaptive controller's or the budget pacer's."""
    realised = (float(counts.items), float(counts.decisions), float(counts.failures))
    every = (*realised, counts.questions)
    if isinstance(source, KnobController):
        return OperatingOutcome(
            kind,
            source.target,
            source.start,
            source.position,
            ladder.value_at(source.position),
            every,
            rounds,
            shortfall_bound=source.shortfall_bound(),
            above_top=source.above_top,
        )
    assert isinstance(source, BudgetPacer)
    return OperatingOutcome(
        kind,
        source.budget,
        start,
        source.position,
        ladder.value_at(source.position),
        every,
        rounds,
        meal_questions=tuple(meal_questions),
    )


def run_operating(
    run: ProtocolRun, calibration_dishes: Iterable[Dish], test_dishes: Iterable[Dish]
) -> OperatingResult | None:
    """The operating phase of ``run`` (None without ``config.operating``)."""
    settings = run.config.operating
    if settings is None:
        return None
    return _Phase(run, settings).carry_out(list(calibration_dishes), list(test_dishes))
