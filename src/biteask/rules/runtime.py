"""What a run checks of every rule as it decides: the verdicts' shape, dtype and range,
and that its inputs stay untouched.

:func:`check_rule` checks a rule once, on random inputs, when its author runs
it; a run cannot assume that was done. Every decision of the offline engine
(``reproduce``, ``study``) and of the live session goes through
:func:`decide_checked`: the verdicts of every rule are checked as
check_rule's ``shapes`` check does (a few attribute reads per call, no pass
over the data), and a rule from outside biteask is handed its features and
workload read-only (views with ``writeable=False``, no copy: a write
raises). biteask's own rules, which each pass check_rule in the test suite,
are given the arrays as they are: the views cost more than a built-in rule's
whole decision, at every call of a study. A rule that fails is a
:class:`RuleFault` naming the rule, its file and what was wrong, not an
error deep in the engine.
"""

from __future__ import annotations

import inspect
from dataclasses import fields
from typing import Any

import numpy as np

from biteask.outputs import FloatArray
from biteask.rules.base import TimestepFeatures, Verdicts, tags_of


class RuleFault(Exception):
    """A rule returned what no run can use, or wrote into its inputs: a bug in the rule."""

    def __init__(self, rule: str, file: str, problem: str) -> None:
        # args hold all three, so the fault pickles back whole from a worker process.
        super().__init__(rule, file, problem)
        self.rule, self.file, self.problem = rule, file, problem

    def __str__(self) -> str:
        return f"rule {self.rule!r} ({self.file}): {self.problem}"


def rule_file(rule: object) -> str:
    """The file the rule's class is defined in (or its module's name, if it has none)."""
    cls = rule if isinstance(rule, type) else type(rule)
    try:
        found = inspect.getsourcefile(cls)
    except TypeError:
        found = None
    return found or cls.__module__


def fault(rule: object, problem: str) -> RuleFault:
    """A :class:`RuleFault` of ``rule`` (its name and file) saying ``problem``."""
    name = getattr(rule, "name", None) or type(rule).__name__
    return RuleFault(str(name), rule_file(rule), problem)


def _frozen(array: np.ndarray) -> np.ndarray:
    view = array.view()
    view.flags.writeable = False
    return view


#: The fields of TimestepFeatures, read once (dataclasses.fields() per call is slow).
_FIELDS: tuple[str, ...] = tuple(f.name for f in fields(TimestepFeatures))


def read_only(features: TimestepFeatures) -> TimestepFeatures:
    """The same features as read-only views (no array is copied).

    Filled field by field, not through ``__init__`` (a frozen dataclass's
    ``__init__`` costs more than the views): this runs at every decision.
    """
    frozen = object.__new__(TimestepFeatures)
    held = frozen.__dict__
    for name in _FIELDS:
        value = getattr(features, name)
        held[name] = None if value is None else _frozen(value)
    return frozen


#: Rule class → whether it is biteask's own (asked at every decision: kept).
_SHIPPED: dict[type, bool] = {}


def shipped(cls: type) -> bool:
    """Whether every class of ``cls``'s MRO is biteask's own (a user's subclass is not)."""
    found = _SHIPPED.get(cls)
    if found is None:
        found = all(k is object or k.__module__.startswith("biteask.") for k in cls.__mro__)
        _SHIPPED[cls] = found
    return found


def decide_checked(
    rule: Any,
    features: TimestepFeatures,
    workload: FloatArray,
    knob: FloatArray | None = None,
    knob_name: str = "epsilon",
) -> Verdicts:
    """``rule.decide_many`` (its knob per lane as ``knob_name=`` if given), its verdicts
    checked; read-only inputs for a rule from outside biteask."""
    if shipped(type(rule)):
        frozen, w = features, workload
    else:
        frozen, w = read_only(features), _frozen(workload)
    try:
        if knob is None:
            verdicts = rule.decide_many(frozen, w)
        else:
            verdicts = rule.decide_many(frozen, w, **{knob_name: _frozen(knob)})
    except ValueError as exc:
        # numpy's words for a write into a read-only array ("assignment destination
        # is read-only", "output array is read-only").
        if "read-only" not in str(exc):
            raise
        raise fault(
            rule, f"decide_many wrote into its features or workload ({exc}); rules only read them"
        ) from exc
    return check_verdicts(rule, verdicts, len(workload))


def check_verdicts(rule: object, verdicts: object, n: int) -> Verdicts:
    """``verdicts`` if they are what the engine can use for ``n`` instances, else a fault.

    ``queried``: a bool array of shape (n,); every quantity a float array of
    shape (n,); the quantities the rule's tags sum over first steps present; a
    prediction set's ``members`` bool (n, k) and ``others`` bool (n,).
    """
    if not isinstance(verdicts, Verdicts):
        raise fault(rule, f"decide_many returned a {type(verdicts).__name__}, not Verdicts")
    # dtype.kind, not dtype == bool or np.issubdtype: the same tests, at a fraction of the cost.
    queried, shape = verdicts.queried, (n,)
    if not (
        isinstance(queried, np.ndarray) and queried.dtype.kind == "b" and queried.shape == shape
    ):
        raise fault(rule, f"queried must be a bool array of shape ({n},), got {_kind(queried)}")
    for key, value in verdicts.quantities.items():
        if not (isinstance(value, np.ndarray) and value.shape == shape and value.dtype.kind == "f"):
            raise fault(
                rule, f"quantity {key!r} must be a float array of shape ({n},), got {_kind(value)}"
            )
    # "covered" is the engine's, from the prediction set; the others are the rule's.
    summed = tags_of(rule).first_step_metrics
    missing = summed and [k for k in summed if k != "covered" and k not in verdicts.quantities]
    if missing:
        raise fault(
            rule, f"tags.first_step_metrics names {missing[0]!r}, a quantity its verdicts lack"
        )
    sets = verdicts.prediction_set
    if sets is not None:
        members, others = sets.members, sets.others
        if not (
            isinstance(members, np.ndarray)
            and members.dtype == bool
            and members.ndim == 2
            and members.shape[0] == n
        ):
            raise fault(
                rule,
                f"prediction_set.members must be a bool array (n={n}, k), got {_kind(members)}",
            )
        if not (isinstance(others, np.ndarray) and others.dtype == bool and others.shape == (n,)):
            raise fault(
                rule,
                f"prediction_set.others must be a bool array of shape ({n},), got {_kind(others)}",
            )
    return verdicts


def _kind(value: object) -> str:
    if isinstance(value, np.ndarray):
        return f"{value.dtype} array of shape {value.shape}"
    return type(value).__name__
