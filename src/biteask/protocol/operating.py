"""Operating points chosen without the test dishes: Learn-then-Test and the adaptive knob.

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

Rules without a knob, the oracle's kin (they read the truth through the
engine) and rules that learn online are not run; a rule that plans the
whole bite runs per module only.
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Iterator, Mapping, Sequence
from dataclasses import dataclass, replace
from typing import TYPE_CHECKING

import numpy as np

from biteask.foods import Dish
from biteask.metrics import Confusion, EndToEndOutcome
from biteask.operating.controller import KnobController
from biteask.operating.ladder import KnobLadder
from biteask.operating.ltt import KnobCounts, LttChoice, choose
from biteask.operating.settings import OperatingSettings
from biteask.operating.steered import Position, Steering, steered
from biteask.protocol.simulation import SplitFeatures, Stage, end_to_end_stages
from biteask.rules import Rule, tags_of
from biteask.spec import END_TO_END, HOLDOUT_SPLIT, Mode, Scope, Split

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


def _targets(config: ProtocolConfig, settings: OperatingSettings) -> list[tuple[Scope, float]]:
    out = []
    for name, target in settings.targets:
        scope = END_TO_END if name == END_TO_END.name else Scope.of(name)
        if scope.end_to_end and not config.end_to_end:
            continue
        out.append((scope, target))
    return out


def _rounds(dishes: Sequence[Dish], count: int, tag: str) -> Iterator[list[Dish]]:
    """``count`` rounds of ``dishes``, every plate image renamed ``image@TAGr`` (fresh draws)."""
    for r in range(count):
        yield [
            replace(
                dish,
                images=tuple(
                    replace(image, image_id=f"{image.image_id}@{tag}{r}") for image in dish.images
                ),
            )
            for dish in dishes
        ]


class _Runs:
    """Runs on one set of features: every rung of some (scope, rule) pairs, or steered ones."""

    def __init__(self, phase: _Phase, features: dict[str, SplitFeatures]) -> None:
        self.phase, self.features = phase, features
        first = next(iter(features.values()))
        self.n_items = int(np.count_nonzero(first.layout >= 0))
        self.module_runs: dict[str, list[list[Stage]]] = {}
        self.module_keys: dict[str, list[tuple[str, str, int | None]]] = {}
        self.e2e_runs: list[list[Stage]] = []
        self.e2e_keys: list[tuple[str, str, int | None]] = []

    def rungs(self, scope: Scope, rule: str, ladder: KnobLadder) -> None:
        """One run per rung (key ``(rule, "rung", i)``)."""
        for i, value in enumerate(ladder.values):
            self._add(scope, rule, "rung", i, self.phase.rules(scope, rule, value))

    def steered(self, scope: Scope, rule: str, ladder: KnobLadder, source: Position) -> None:
        """One run of the rule steered by ``source`` (key ``(rule, "steered", None)``)."""
        # The controller's climb after a failure should reach the item's own retry.
        steering = Steering(ladder, source, per_decision=True)
        per_value = [self.phase.rules(scope, rule, v) for v in ladder.values]
        names = list(per_value[0])
        made = {
            name: steered([rules[name] for rules in per_value], steering, leader=k == 0)
            for k, name in enumerate(names)
        }
        self._add(scope, rule, "steered", None, made)

    def _add(
        self, scope: Scope, rule: str, kind: str, index: int | None, rules: Mapping[str, Rule]
    ) -> None:
        if scope.end_to_end:
            self.e2e_runs.append(end_to_end_stages(self.features[rule], dict(rules)))
            self.e2e_keys.append((rule, kind, index))
            return
        (module_rule,) = rules.values()
        module = next(m for m in self.phase.run.modules if m.name == scope.name)
        stage = Stage(module, module_rule, self.features[rule].features(module.name))
        self.module_runs.setdefault(scope.name, []).append([stage])
        self.module_keys.setdefault(scope.name, []).append((rule, kind, index))

    def simulate(
        self, split: Split
    ) -> Iterator[tuple[Scope, tuple[str, str, int | None], KnobCounts]]:
        """Every run's counts."""
        run, n_items = self.phase.run, self.n_items
        for name, runs in self.module_runs.items():
            outcomes = run.simulate(self.features, runs, split, Mode.MODULE, False)
            for key, outcome in zip(self.module_keys[name], outcomes, strict=True):
                yield Scope.of(name), key, _module_counts(outcome.confusions[0], n_items)
        if self.e2e_runs:
            outcomes = run.simulate(self.features, self.e2e_runs, split, Mode.END_TO_END, False)
            for key, outcome in zip(self.e2e_keys, outcomes, strict=True):
                yield END_TO_END, key, _e2e_counts(outcome.end_to_end, n_items)


def _rows(features: dict[str, SplitFeatures], rows: slice) -> dict[str, SplitFeatures]:
    """The features of dishes ``rows`` only (the same arrays; shared objects stay shared)."""
    made: dict[int, SplitFeatures] = {}
    for f in features.values():
        if id(f) not in made:
            made[id(f)] = replace(f, layout=f.layout[rows])
    return {name: made[id(f)] for name, f in features.items()}


def _module_counts(confusion: Confusion, items: int) -> KnobCounts:
    return KnobCounts(items, confusion.n, confusion.fn, float(confusion.n_queries))


def _e2e_counts(outcome: EndToEndOutcome, items: int) -> KnobCounts:
    return KnobCounts(
        items, outcome.timesteps, outcome.timesteps - outcome.successes, float(outcome.questions)
    )


def _add(a: KnobCounts | None, b: KnobCounts) -> KnobCounts:
    if a is None:
        return b
    return KnobCounts(
        a.items + b.items,
        a.decisions + b.decisions,
        a.failures + b.failures,
        a.questions + b.questions,
    )


class _Phase:
    """The operating phase of one run (see the module docstring)."""

    def __init__(self, run: ProtocolRun, settings: OperatingSettings) -> None:
        self.run, self.settings = run, settings
        config = run.config
        self.targets = _targets(config, settings)
        self.fitted: dict[tuple[str, str, float], Rule] = {}
        self.pairs = [
            (scope, target, rule, ladder)
            for scope, target in self.targets
            for rule in config.rules
            if operable(config, rule, scope) and (ladder := ladder_of(config, rule)) is not None
        ]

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

    def rung_counts(
        self,
        rounds: Sequence[list[Dish]],
        rng: np.random.Generator,
        split: Split,
        sources: Mapping[tuple[Scope, str], Position] | None = None,
        side_by_side: int = 1,
    ) -> tuple[dict[tuple[Scope, str], list[KnobCounts]], dict[tuple[Scope, str], KnobCounts]]:
        """Every rung's counts over ``rounds``, and the steered runs' with ``sources``.

        Every round is drawn at once; the rungs run over all of them in one
        pass (they learn nothing), the steered runs ``side_by_side`` rounds
        at a time, in order, so a controller meets the rounds in turn.
        """
        features = self.run.features([d for r in rounds for d in r], rng, draws=True)
        everything = _Runs(self, features)
        for scope, _, rule, ladder in self.pairs:
            everything.rungs(scope, rule, ladder)
        rung_totals: dict[tuple[Scope, str], list[KnobCounts]] = {
            (scope, rule): [] for scope, _, rule, _ in self.pairs
        }
        for scope, (rule, _, _), counts in everything.simulate(split):
            rung_totals[(scope, rule)].append(counts)  # in rung order
        steered_totals: dict[tuple[Scope, str], KnobCounts] = {}
        if sources is None:
            return rung_totals, steered_totals
        first = 0
        for at in range(0, len(rounds), side_by_side):
            size = sum(len(r) for r in rounds[at : at + side_by_side])
            one = _Runs(self, _rows(features, slice(first, first + size)))
            first += size
            for scope, _, rule, ladder in self.pairs:
                one.steered(scope, rule, ladder, sources[(scope, rule)])
            for scope, (rule, _, _), counts in one.simulate(split):
                steered_totals[(scope, rule)] = _add(steered_totals.get((scope, rule)), counts)
        return rung_totals, steered_totals

    def carry_out(
        self, calibration_dishes: Sequence[Dish], test_dishes: Sequence[Dish]
    ) -> OperatingResult:
        """LTT on the calibration draws, then both streams (see the module docstring)."""
        seed, s = self.run.config.seed, self.settings
        timesteps = self.run.config.settings.max_timesteps
        tuned, _ = self.rung_counts(
            list(_rounds(calibration_dishes, s.calibration_rounds, "tune")),
            np.random.default_rng([seed, LTT_STREAM]),
            Split.CALIBRATION,
        )
        ltt = {
            (scope, rule): choose(tuned[(scope, rule)], target, timesteps, s.delta, s.mix_steps)
            for scope, target, rule, _ in self.pairs
        }
        result = OperatingResult(ltt, {}, {})
        n_cal = sum(len(d.images) for d in calibration_dishes)
        if s.holdout_items > 0 and n_cal:
            rounds = math.ceil(s.holdout_items / n_cal)
            # The holdout stands for the population: its rounds meet the controller
            # HOLDOUT_SIDE_BY_SIDE at a time (a stream of fewer, larger steps).
            self.stream(
                result,
                HOLDOUT_SPLIT,
                calibration_dishes,
                rounds,
                HOLDOUT_STREAM,
                HOLDOUT_SIDE_BY_SIDE,
            )
        self.stream(result, Split.TEST.value, test_dishes, s.stream_rounds, TEST_STREAM)
        return result

    def stream(
        self,
        result: OperatingResult,
        name: str,
        dishes: Sequence[Dish],
        count: int,
        word: int,
        side_by_side: int = 1,
    ) -> None:
        """One split's stream of ``count`` rounds of ``dishes`` (random stream [seed, word]);
        the steered runs meet ``side_by_side`` rounds at a time."""
        s = self.settings
        controllers = {
            (scope, rule): KnobController(
                target,
                s.gamma,
                result.ltt[(scope, rule)].position if s.start == "ltt" else ladder.top,
                top=ladder.top,
            )
            for scope, target, rule, ladder in self.pairs
        }
        split = Split.TEST if name == Split.TEST.value else Split.CALIBRATION
        rung_totals, steered_totals = self.rung_counts(
            list(_rounds(dishes, count, name)),
            np.random.default_rng([self.run.config.seed, word]),
            split,
            controllers if "adaptive" in s.methods else None,
            side_by_side,
        )
        for scope, target, rule, ladder in self.pairs:
            counts = tuple(rung_totals[(scope, rule)])
            result.rungs[(scope, rule, name)] = (counts, count)
            choice = result.ltt[(scope, rule)]
            if "ltt" in s.methods:
                lower, weight = ladder.split(choice.position)
                upper = counts[min(lower + 1, len(counts) - 1)]
                result.outcomes[(scope, rule, "ltt", name)] = OperatingOutcome(
                    "ltt",
                    target,
                    choice.position,
                    choice.position,
                    ladder.value_at(choice.position),
                    counts[lower].mixed(upper, weight),
                    count,
                    certified=choice.certified,
                    p_value=choice.p_value,
                )
            if "adaptive" in s.methods:
                controller = controllers[(scope, rule)]
                c = steered_totals[(scope, rule)]
                result.outcomes[(scope, rule, "adaptive", name)] = OperatingOutcome(
                    "adaptive",
                    target,
                    controller.start,
                    controller.position,
                    ladder.value_at(controller.position),
                    (float(c.items), float(c.decisions), float(c.failures), c.questions),
                    count,
                    shortfall_bound=controller.shortfall_bound(),
                    above_top=controller.above_top,
                )


def run_operating(
    run: ProtocolRun, calibration_dishes: Iterable[Dish], test_dishes: Iterable[Dish]
) -> OperatingResult | None:
    """The operating phase of ``run`` (None without ``config.operating``)."""
    settings = run.config.operating
    if settings is None:
        return None
    return _Phase(run, settings).carry_out(list(calibration_dishes), list(test_dishes))
