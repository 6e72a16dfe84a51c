"""What a run checks of every rule as it decides: the verdicts' shape, dtype and range,
and that its inputs stay untouched.

:func:`check_rule` checks a rule once, on random inputs, when its author runs
it; a run cannot assume that was done. Every decision of the offline engine
(``reproduce``, ``study``) and of the live session goes through
:func:`decide_checked`: the features and the workload are handed over
read-only (views with ``writeable=False``, no copy: a write raises), and the
verdicts are checked as check_rule's ``shapes`` check does (a few
attribute reads per call, no pass over the data). A rule that fails is a
:class:`RuleFault` naming the rule, its file and what was wrong, not an
error deep in the engine.
"""

from __future__ import annotations

import inspect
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


def read_only(features: TimestepFeatures) -> TimestepFeatures:
    """The same features as read-only views (no array is copied)."""
    return features.map(_frozen)


def decide_checked(
    rule: Any, features: TimestepFeatures, workload: FloatArray, epsilon: FloatArray | None = None
) -> Verdicts:
    """``rule.decide_many`` on read-only inputs (``epsilon=`` if given), its verdicts checked."""
    frozen, w = read_only(features), _frozen(workload)
    try:
        if epsilon is None:
            verdicts = rule.decide_many(frozen, w)
        else:
            verdicts = rule.decide_many(frozen, w, epsilon=_frozen(epsilon))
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
    queried = verdicts.queried
    if not (isinstance(queried, np.ndarray) and queried.dtype == bool and queried.shape == (n,)):
        raise fault(rule, f"queried must be a bool array of shape ({n},), got {_kind(queried)}")
    for key, value in verdicts.quantities.items():
        if not (
            isinstance(value, np.ndarray)
            and value.shape == (n,)
            and np.issubdtype(value.dtype, np.floating)
        ):
            raise fault(
                rule, f"quantity {key!r} must be a float array of shape ({n},), got {_kind(value)}"
            )
    # "covered" is the engine's, from the prediction set; the others are the rule's.
    summed = tags_of(rule).first_step_metrics
    missing = [k for k in summed if k != "covered" and k not in verdicts.quantities]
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
