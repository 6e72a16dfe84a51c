"""Rules that use the strongest signal the robot has: the last attempt at this item failed.

* ``AskAtRetry`` (``ask_at_retry``) — asks iff ``attempt >= k``, whatever the
  confidence or workload; ``k`` (2 … 5) is its knob, swept like ε.
* ``RULE+retry`` for any rule (:func:`with_retry`): the rule decides the first
  attempt at an item, any retry asks. ``rule_2+retry``, ``conformal+retry``,
  ``path/to/mine.py:Mine+retry``.

A retry happens only after a failed attempt that the robot or the person
reported (offline: a wrong silent answer), so these rules read ``attempt``
only, never the truth. Failures persist (every m2 failure of the paper's
Table I lasts all five timesteps), which is why asking at a retry pays.
"""

from __future__ import annotations

import importlib
from typing import Any, cast

import numpy as np

from biteask.errors import BiteaskInputError
from biteask.outputs import BoolArray, FloatArray
from biteask.rules.base import Rule, RuleTags, TimestepFeatures, Verdicts, tags_of

#: What names the retry form of a rule: ``NAME+retry``.
RETRY_SUFFIX = "+retry"


def _attempts(rule: Rule, features: TimestepFeatures) -> np.ndarray:
    if features.attempt is None:
        raise ValueError(f"{rule.name} needs the item's history (features.attempt)")
    return features.attempt


class AskAtRetry(Rule):
    """Ask iff this is attempt ``k`` or later at the item (``k`` ≥ 2: the first acts alone).

    >>> from biteask.outputs import Candidate, ModuleOutput
    >>> from biteask.rules.history import ItemHistory
    >>> out = [ModuleOutput((Candidate("banana", 40.0),))]
    >>> rule = AskAtRetry(k=3)
    >>> [rule.decide(out, 0.9, ItemHistory(a, a - 1)).queried for a in (1, 2, 3, 4)]
    [False, False, True, True]
    """

    name = "ask_at_retry"
    title = "ASK AT RETRY"
    colour = "darkgoldenrod"
    marker = "P"
    tags = RuleTags(knob="k", knob_grid=(2, 3, 4, 5), knob_asks_more="smaller")

    def __init__(self, k: int = 2) -> None:
        if isinstance(k, bool) or not isinstance(k, int) or k < 1:
            raise BiteaskInputError("k", f"ask_at_retry's k must be an integer >= 1, got {k!r}")
        self.k = k

    def decide_many(self, features: TimestepFeatures, workload: FloatArray) -> Verdicts:
        """Asks where ``attempt >= k``; logs c*, the attempt and k."""
        attempt = _attempts(self, features)
        quantities = {
            "c_star": features.c_star,
            "attempt": attempt.astype(np.float64),
            "k": np.full(workload.shape, float(self.k)),
        }
        return Verdicts(attempt >= self.k, {**quantities, **self.common(workload)})


def _retry_verdicts(rule: Rule, features: TimestepFeatures, verdicts: Verdicts) -> Verdicts:
    """``verdicts`` with every retry asking; ``retry`` (1.0 at a retry) logged."""
    retry = _attempts(rule, features) >= 2
    queried: BoolArray = verdicts.queried | retry
    quantities = {**verdicts.quantities, "retry": retry.astype(np.float64)}
    return Verdicts(queried, quantities, verdicts.prediction_set)


_CACHE: dict[type[Rule], type[Rule]] = {}


def with_retry(base: type[Rule]) -> type[Rule]:
    """The rule ``base`` on first attempts, asking at every retry: ``NAME+retry``.

    The new class is a subclass of ``base`` (its parameters, ``fit``, knob and
    tags are ``base``'s); only its decisions at ``attempt >= 2`` change. A
    prediction set is kept, so coverage on first attempts (the conformal
    guarantee) is ``base``'s own. The same ``base`` gives the same class.
    """
    if base.name.endswith(RETRY_SUFFIX):
        return base
    if base in _CACHE:
        return _CACHE[base]
    tags = tags_of(base)
    namespace: dict[str, Any] = {
        "name": base.name + RETRY_SUFFIX,
        "title": base.title + " + RETRY",
        "colour": base.colour,
        "marker": base.marker,
        "tags": tags,
        # Found again by name in another process (a study's workers unpickle the
        # config's classes): see the module's ``__getattr__``.
        "__module__": __name__,
        "__qualname__": _pickle_name(base),
        "__doc__": f"{base.__name__} on first attempts; every retry asks.",
    }
    if tags.epsilon_elementwise:

        def decide_eps(
            self: Rule,
            features: TimestepFeatures,
            workload: FloatArray,
            epsilon: FloatArray | None = None,
        ) -> Verdicts:
            inner = cast(Any, super(cls, self)).decide_many(features, workload, epsilon=epsilon)
            return _retry_verdicts(self, features, inner)

        namespace["decide_many"] = decide_eps
    else:

        def decide(self: Rule, features: TimestepFeatures, workload: FloatArray) -> Verdicts:
            inner = cast(Any, super(cls, self)).decide_many(features, workload)
            return _retry_verdicts(self, features, inner)

        namespace["decide_many"] = decide
    if tags.plans_bite:
        namespace.update(_bite_methods(base))
    cls = cast(type[Rule], type(base.__name__ + "Retry", (base,), namespace))
    _CACHE[base] = cls
    return cls


def _bite_methods(base: type[Rule]) -> dict[str, Any]:
    """A bite rule's own calls (``plan``, or ``first`` and ``second``), every retry asking."""
    planner: Any = base  # the bite calls are not in QueryRule
    methods: dict[str, Any] = {}
    if hasattr(base, "plan"):

        def plan(self: Rule, m1: TimestepFeatures, *args: Any) -> tuple[Any, ...]:
            ask1, ask2, quantities = planner.plan(self, m1, *args)
            retry = _attempts(self, m1) >= 2
            return ask1 | retry, ask2 | retry, quantities

        methods["plan"] = plan
    if hasattr(base, "second"):

        def first(self: Rule, m1: TimestepFeatures, *args: Any) -> Verdicts:
            return _retry_verdicts(self, m1, planner.first(self, m1, *args))

        def second(self: Rule, m1: TimestepFeatures, *args: Any) -> Verdicts:
            return _retry_verdicts(self, m1, planner.second(self, m1, *args))

        methods["first"], methods["second"] = first, second
    return methods


def _pickle_name(base: type[Rule]) -> str:
    """``module/path:Qual/Name+retry``: a name with no dots, which pickle reads whole."""
    module = base.__module__.replace(".", "/")
    return f"{module}:{base.__qualname__.replace('.', '/')}{RETRY_SUFFIX}"


def __getattr__(name: str) -> type[Rule]:
    """The retry class of a pickled name (:func:`_pickle_name`), built in this process."""
    if not name.endswith(RETRY_SUFFIX) or ":" not in name:
        raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
    module_name, _, qualname = name[: -len(RETRY_SUFFIX)].partition(":")
    found: Any = importlib.import_module(module_name.replace("/", "."))
    for part in qualname.split("/"):
        found = getattr(found, part)
    return with_retry(cast(type[Rule], found))
