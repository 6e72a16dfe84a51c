"""``check_rule``: the conformance check every rule author runs (and every built-in passes).

It checks what the engine relies on and cannot see from a rule's attributes:

* ``params`` — the rule's parameters are its constructor's: ``clone()``
  rebuilds it with the same ``get_params()``, and each value of its own
  knob's grid builds a rule that holds it;
* ``before_fit`` — a rule that learns refuses to decide before ``fit`` with
  :class:`~biteask.rules.NotFittedError`;
* ``not_mutated`` — deciding changes none of its inputs;
* ``shapes`` — ``queried`` is a bool array and every quantity a float array,
  one value per instance (a prediction set: ``(n, k)`` and ``(n,)`` bools);
* ``one_equals_many`` — ``decide`` on one instance gives what
  ``decide_many`` gives that instance among many;
* ``merged_sweep`` — for a rule tagged ``epsilon_elementwise``, one call with
  a per-instance ε gives, bit for bit, what separate rules at each ε give.

The inputs are many instances of seeded random model outputs over the
module's answer space, with random item histories (and each decision's
draw, for a rule that asks at random). For the oracle (tag ``oracle``) the
checks apply to its own ``decide_many`` (who may be asked); that the engine
keeps exactly the wrong answers is not a rule's to check (the engine's tests
do). ::

    from biteask.rules import check_rule
    check_rule("examples/ask_at_retry_rule.py:AskAtRetry")
"""

from __future__ import annotations

import inspect
from collections.abc import Sequence
from dataclasses import fields
from typing import Any

import numpy as np

from biteask.calibration import CalibrationData
from biteask.outputs import Candidate, FloatArray, ModuleOutput, OutputArrays, Vocabulary
from biteask.rules.base import (
    NotFittedError,
    Rule,
    TimestepFeatures,
    Verdicts,
    knob_value,
    tags_of,
)
from biteask.rules.conformal import AlphaSchedule
from biteask.rules.history import HistoryArrays, ItemHistory
from biteask.rules.registry import build_rule, resolve_rule
from biteask.spec import Module, module_named

#: The checks, in the order they run.
CHECKS: tuple[str, ...] = (
    "params",
    "before_fit",
    "not_mutated",
    "shapes",
    "one_equals_many",
    "merged_sweep",
)


class RuleCheckError(AssertionError):
    """A rule failed one check of :func:`check_rule` (``check`` names it)."""

    def __init__(self, rule: str, check: str, problem: str) -> None:
        self.check = check
        super().__init__(f"{rule} fails check_rule's {check!r} check: {problem}")


def check_rule(
    rule: type[Rule] | Rule | str,
    calibration: CalibrationData | None = None,
    *,
    module: Module | str = "m1",
    epsilons: Sequence[float] = (0.1, 0.35, 0.5),
    n_instances: int = 64,
    seed: int = 0,
) -> tuple[str, ...]:
    """Run every check on ``rule`` (a class, an instance, or a ``--rules`` name); the checks passed.

    A failed check raises :class:`RuleCheckError` naming it. ``calibration``
    (both modules' data) fits the rule; by default one calibration run of the
    built-in simulator on the built-in calibration dishes (seed ``seed``).
    """
    cls = resolve_rule(rule) if isinstance(rule, str | type) else type(rule)
    given = rule if isinstance(rule, Rule) else None
    data = calibration if calibration is not None else default_calibration(seed)
    where = module_named(module)
    case = _Case(cls, given, data, where, tuple(epsilons))
    inputs = _Inputs.draw(
        data.of(where).outputs.vocabulary, tags_of(cls).uses_batch, n_instances, seed
    )
    case.params()
    case.before_fit(inputs)
    fitted = case.fit(case.build())
    case.not_mutated(fitted, inputs)
    verdicts = case.shapes(fitted, inputs)
    case.one_equals_many(fitted, inputs, verdicts)
    if tags_of(cls).epsilon_elementwise:
        case.merged_sweep(inputs)
        return CHECKS
    return CHECKS[:-1]


def default_calibration(seed: int = 0) -> CalibrationData:
    """Both modules' calibration data from the built-in simulator and calibration dishes."""
    from biteask.backends.base import action_vocabulary, label_vocabulary
    from biteask.backends.simulated.backend import SimulatedBackend
    from biteask.foods import default_catalog, load_dishes, split_dishes
    from biteask.protocol.calibrate import build_calibration

    catalog = default_catalog()
    dishes = split_dishes(load_dishes(catalog), "calibration")
    images = [image for dish in dishes for image in dish.images]
    backend = SimulatedBackend(catalog, seed=seed)
    rng = np.random.default_rng(seed)
    return build_calibration(
        backend, images, rng, label_vocabulary(catalog), action_vocabulary(catalog)
    )


class _Inputs:
    """Seeded random outputs of many instances, their features, workloads and histories."""

    def __init__(
        self, outputs: list[list[ModuleOutput]], workload: FloatArray, histories: list[ItemHistory]
    ) -> None:
        self.outputs, self.workload, self.histories = outputs, workload, histories
        vocabulary = Vocabulary()
        packed = [OutputArrays.from_outputs(o, vocabulary, width=3) for o in outputs]
        batch = OutputArrays(
            vocabulary,
            np.stack([p.token_ids for p in packed]),
            np.stack([p.confidences for p in packed]),
        )
        self.features = TimestepFeatures.from_batch(batch).with_history(
            HistoryArrays(
                np.array([h.attempt for h in histories], dtype=np.int64),
                np.array([h.failures for h in histories], dtype=np.int64),
                np.array([h.asked for h in histories]),
                np.array([h.upstream_asked for h in histories]),
                draw=np.array([h.draw for h in histories], dtype=np.float64),
                food_failures=np.array([h.food_failures for h in histories], dtype=np.int64),
                food_asked=np.array([h.food_asked for h in histories]),
            )
        )

    @classmethod
    def draw(cls, vocabulary: Vocabulary, uses_batch: bool, n: int, seed: int) -> _Inputs:
        """``n`` instances over ``vocabulary`` (10 trials each for a batch rule, else 1)."""
        rng = np.random.default_rng([seed, 16])
        tokens = list(vocabulary.tokens) or ["a", "b", "c"]
        trials = 10 if uses_batch else 1
        outputs = []
        for _ in range(n):
            rows = []
            for _ in range(trials):
                picked = rng.choice(len(tokens), size=min(3, len(tokens)), replace=False)
                confidences = np.sort(np.round(rng.dirichlet(np.ones(len(picked))) * 100, 2))[::-1]
                rows.append(
                    ModuleOutput(
                        tuple(
                            Candidate(tokens[i], float(c))
                            for i, c in zip(picked, confidences, strict=True)
                        )
                    )
                )
            outputs.append(rows)
        attempts = rng.integers(1, 6, size=n)
        # Each decision's draw (a rule that asks at random) from a stream of its own.
        draws = np.random.default_rng([seed, 17]).random(n)
        histories = [
            ItemHistory(
                int(a), int(a) - 1, bool(rng.random() < 0.5), bool(rng.random() < 0.5), float(d)
            )
            for a, d in zip(attempts, draws, strict=True)
        ]
        return cls(outputs, np.round(rng.uniform(0.0, 1.0, size=n), 4), histories)


class _Case:
    """One rule class under check, with what fits it."""

    def __init__(
        self,
        cls: type[Rule],
        given: Rule | None,
        data: CalibrationData,
        module: Module,
        epsilons: tuple[float, ...],
    ) -> None:
        self.cls, self.given, self.data, self.module = cls, given, data, module
        self.epsilons = epsilons
        self.label = cls.name

    def fail(self, check: str, problem: str) -> RuleCheckError:
        return RuleCheckError(self.label, check, problem)

    def build(self, epsilon: float | None = None) -> Rule:
        """A new, unfitted rule of the class (at ``epsilon``, or the sweep's first ε)."""
        if self.given is not None:
            return self.given.clone() if epsilon is None else self.given.clone(epsilon=epsilon)
        eps = epsilon if epsilon is not None else self.epsilons[0]
        return build_rule(
            self.cls, eps if tags_of(self.cls).takes_epsilon else None, AlphaSchedule()
        )

    def fit(self, rule: Rule) -> Rule:
        """``rule`` fitted on the module's (or the whole bite's) calibration data."""
        if tags_of(rule).fits_bite:
            bite_rule: Any = rule
            fitted: Rule = bite_rule.fit_bite(self.data, self.module)
            return fitted
        return rule.fit(self.data.of(self.module))

    def params(self) -> None:
        self.knob()
        rule = self.build()
        try:
            again = rule.clone()
        except Exception as exc:
            problem = f"clone() cannot rebuild it from get_params(): {exc!r}"
            raise self.fail("params", problem) from exc
        wanted = _init_names(type(rule))
        missing = [n for n in wanted if n not in rule.get_params()]
        if missing:
            raise self.fail(
                "params",
                f"get_params() has no {', '.join(missing)}: store each constructor "
                "argument under its own name (self.threshold = threshold)",
            )
        if type(again) is not type(rule) or _params(again) != _params(rule):
            raise self.fail(
                "params",
                f"clone() gives {_params(again)}, not {_params(rule)}: store each "
                "constructor argument under its own name",
            )

    def knob(self) -> None:
        """Each value of a rule's own knob grid builds a rule holding that value."""
        tags = tags_of(self.cls)
        if self.given is not None or tags.takes_epsilon or tags.knob is None:
            return
        for value in tags.knob_grid:
            try:
                held = knob_value(build_rule(self.cls, value))
            except Exception as exc:
                raise self.fail("params", f"{tags.knob}={value} cannot be built: {exc!r}") from exc
            if held != float(value):
                raise self.fail(
                    "params",
                    f"built with {tags.knob}={value} it holds {tags.knob}={held}: store the "
                    "knob under its own name",
                )

    def before_fit(self, inputs: _Inputs) -> None:
        learns = tags_of(self.cls).fits_bite or self.cls.fit is not Rule.fit
        if not learns:
            return
        try:
            self.build().decide_many(inputs.features, inputs.workload)
        except NotFittedError:
            return
        except Exception as exc:
            raise self.fail(
                "before_fit", f"deciding before fit raised {exc!r}, not NotFittedError"
            ) from exc
        raise self.fail("before_fit", "it decides before fit (raise NotFittedError)")

    def shapes(self, rule: Rule, inputs: _Inputs) -> Verdicts:
        n = len(inputs.workload)
        verdicts = rule.decide_many(inputs.features, inputs.workload)
        if not isinstance(verdicts, Verdicts):
            raise self.fail(
                "shapes", f"decide_many returned a {type(verdicts).__name__}, not Verdicts"
            )
        queried = verdicts.queried
        if not (
            isinstance(queried, np.ndarray) and queried.dtype == bool and queried.shape == (n,)
        ):
            raise self.fail(
                "shapes", f"queried must be a bool array of shape ({n},), got {_kind(queried)}"
            )
        for key, value in verdicts.quantities.items():
            ok = isinstance(value, np.ndarray) and value.shape == (n,)
            if not ok or not np.issubdtype(value.dtype, np.floating):
                raise self.fail(
                    "shapes",
                    f"quantity {key!r} must be a float array of shape ({n},), got {_kind(value)}",
                )
        sets = verdicts.prediction_set
        if sets is not None and (sets.members.shape[0] != n or sets.others.shape != (n,)):
            raise self.fail("shapes", "the prediction set must have one row per instance")
        return verdicts

    def not_mutated(self, rule: Rule, inputs: _Inputs) -> None:
        before = _snapshot(inputs.features), inputs.workload.copy()
        rule.decide_many(inputs.features, inputs.workload)
        after = _snapshot(inputs.features), inputs.workload
        for name, old in before[0].items():
            if not np.array_equal(old, after[0][name], equal_nan=True):
                raise self.fail("not_mutated", f"decide_many changed its features' {name!r}")
        if not np.array_equal(before[1], after[1]):
            raise self.fail("not_mutated", "decide_many changed the workload array")

    def one_equals_many(self, rule: Rule, inputs: _Inputs, verdicts: Verdicts) -> None:
        for i, (outputs, history) in enumerate(zip(inputs.outputs, inputs.histories, strict=True)):
            one = rule.decide(outputs, float(inputs.workload[i]), history)
            many = {k: float(v[i]) for k, v in verdicts.quantities.items()}
            if one.queried != bool(verdicts.queried[i]) or not _same(one.quantities, many):
                raise self.fail(
                    "one_equals_many",
                    f"instance {i}: decide gives {one.queried} {one.quantities}, decide_many "
                    f"{bool(verdicts.queried[i])} {many}",
                )

    def merged_sweep(self, inputs: _Inputs) -> None:
        n = len(inputs.workload)
        rules = [self.fit(self.build(e)) for e in self.epsilons]
        apart = [r.decide_many(inputs.features, inputs.workload) for r in rules]
        tiled = inputs.features.map(lambda a: np.concatenate([a] * len(rules)))
        lanes: Any = rules[0]
        merged = lanes.decide_many(
            tiled,
            np.tile(inputs.workload, len(rules)),
            epsilon=np.repeat(np.array(self.epsilons, dtype=np.float64), n),
        )
        for j, alone in enumerate(apart):
            part = slice(j * n, (j + 1) * n)
            same = np.array_equal(merged.queried[part], alone.queried) and set(
                merged.quantities
            ) == set(alone.quantities)
            same = same and all(
                np.array_equal(merged.quantities[k][part], v, equal_nan=True)
                for k, v in alone.quantities.items()
            )
            if not same:
                raise self.fail(
                    "merged_sweep",
                    f"at ε = {self.epsilons[j]} one call with epsilon= differs from a rule "
                    "built at that ε (read ε only from the epsilon argument, elementwise)",
                )


def _init_names(cls: type) -> list[str]:
    parameters = inspect.signature(cls.__init__).parameters.values()  # type: ignore[misc]
    return [
        p.name
        for p in parameters
        if p.name != "self" and p.kind not in (p.VAR_POSITIONAL, p.VAR_KEYWORD)
    ]


def _params(rule: Rule) -> dict[str, str]:
    return {k: repr(v) for k, v in rule.get_params().items()}


def _array(value: object, n: int) -> bool:
    return isinstance(value, np.ndarray) and value.shape == (n,)


def _kind(value: object) -> str:
    if isinstance(value, np.ndarray):
        return f"{value.dtype} array of shape {value.shape}"
    return type(value).__name__


def _snapshot(features: TimestepFeatures) -> dict[str, np.ndarray]:
    out = {}
    for f in fields(features):
        value = getattr(features, f.name)
        if value is not None:
            out[f.name] = np.array(value, copy=True)
    return out


def _same(a: dict[str, float], b: dict[str, float]) -> bool:
    if set(a) != set(b):
        return False
    return all(a[k] == b[k] or (np.isnan(a[k]) and np.isnan(b[k])) for k in a)
