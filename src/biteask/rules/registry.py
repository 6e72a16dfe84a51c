"""Rules by name: the built-in rules, rules named as ``module:Class``, and how reports show them.

:func:`resolve_rule` turns what a user names (a built-in name, a rule class,
or ``"package.module:ClassName"``, or ``"path/to/file.py:ClassName"``) into a
rule class, checked at once so that a bad rule fails before the protocol
runs, not in the report after it. Every class it resolves is remembered, so
:func:`describe_rule` shows a user's rule with its own title, colour and
marker.
"""

from __future__ import annotations

import importlib
import inspect
import sys
from collections.abc import Callable
from dataclasses import dataclass
from importlib.metadata import entry_points
from pathlib import Path
from typing import cast

from biteask.calibration import ConfidenceIntervals
from biteask.errors import BiteaskInputError
from biteask.plugins.files import load_file_object
from biteask.rules.base import QueryRule, Rule, tags_of
from biteask.rules.builtin import AlwaysQuery, NeverQuery, Rule1a, Rule1b, Rule2
from biteask.rules.conformal import AlphaSchedule, Conformal, ConformalJoint, ConformalOnline
from biteask.rules.expected_cost import ExpectedCost
from biteask.rules.expected_cost_batch import ExpectedCostBatch
from biteask.rules.expected_cost_bite import ExpectedCostBite
from biteask.rules.expected_cost_bite_batch import ExpectedCostBiteBatch
from biteask.rules.reference import Oracle, PerfectBlame, Random, ThinnedOracle
from biteask.rules.retry import RETRY_SUFFIX, AskAtRetry, with_retry
from biteask.rules.which_module import AskBoth, AskM1First, WhichModule

#: The rules of this package, by name.
BUILTIN_RULES: dict[str, type[Rule]] = {
    cls.name: cls
    for cls in (
        NeverQuery,
        AlwaysQuery,
        Rule1a,
        Rule1b,
        Rule2,
        Conformal,
        ConformalJoint,
        ConformalOnline,
        WhichModule,
        AskBoth,
        AskM1First,
        Random,
        Oracle,
        ThinnedOracle,
        PerfectBlame,
        AskAtRetry,
        ExpectedCost,
        ExpectedCostBite,
        ExpectedCostBatch,
        ExpectedCostBiteBatch,
    )
}
RULE_NAMES: tuple[str, ...] = tuple(BUILTIN_RULES)
#: The rules of the paper's tables, in their order.
PAPER_RULES: tuple[str, ...] = ("baseline", "rule_1a", "rule_1b", "rule_2")
#: The rules beyond the paper (issue 10; ``docs/rules.md``).
BEYOND_PAPER_RULES: tuple[str, ...] = (
    "conformal",
    "conformal_joint",
    "conformal_online",
    "which_module",
    "which_module_both",
    "which_module_m1_first",
    "ask_at_retry",
    "expected_cost",
    "expected_cost_bite",
    "expected_cost_batch",
    "expected_cost_bite_batch",
)
#: The references every study can run beside the rules (not for use with a person).
REFERENCE_RULES: tuple[str, ...] = ("random", "oracle", "thinned_oracle", "perfect_blame")
#: Rule classes resolved from outside the package, by name.
_RESOLVED: dict[str, type[Rule]] = {}
#: What a rule class must define (subclassing :class:`Rule` gives the rest).
_REQUIRED = ("name", "title", "colour", "decide_many")
_ENGINE = ("marker", "epsilon", "fit")


@dataclass(frozen=True)
class RuleInfo:
    """How reports and plots show a rule: its name, title, colour and marker.

    ``takes_epsilon`` says whether the rule depends on ε; ``knob`` names the
    knob the protocol sweeps (``epsilon`` for such a rule, a rule's own such as
    ``k``, None when it is not swept).
    """

    name: str
    title: str
    colour: str
    marker: str
    takes_epsilon: bool
    knob: str | None = None

    @property
    def swept(self) -> bool:
        """Whether the protocol sweeps a knob of this rule."""
        return self.knob is not None

    def format_knob(self, value: float | None) -> str:
        """A chosen knob value as reports show it: ``0.40`` for ε, ``k 3`` for another, ``-``."""
        if value is None:
            return "-"
        if self.knob in (None, "epsilon"):
            return f"{value:.2f}"
        return f"{self.knob} {value:g}"


def _rule_class(name: str) -> type[Rule] | None:
    return BUILTIN_RULES.get(name) or _RESOLVED.get(name)


def describe_rule(name: str) -> RuleInfo:
    """What reports and plots show for the rule called ``name``.

    A built-in rule or one :func:`resolve_rule` has seen is shown with its
    class's attributes. A name no rule class is known by (a decision log of a
    rule defined in a file not imported here) is shown by its name, in black
    with a dot.
    """
    cls = _rule_class(name)
    if cls is None:
        return RuleInfo(name, name.upper().replace("_", " "), "black", ".", False)
    tags = tags_of(cls)
    return RuleInfo(
        cls.name, cls.title, cls.colour, cls.marker, tags.takes_epsilon, tags.swept_knob
    )


class _Titles(dict[str, str]):
    """The built-in titles; any other name falls back to :func:`describe_rule`."""

    def __missing__(self, name: str) -> str:
        return describe_rule(name).title


#: Rule name → title (kept for readers of the old table; prefer :func:`describe_rule`).
RULE_TITLES: dict[str, str] = _Titles({n: c.title for n, c in BUILTIN_RULES.items()})


def rule_takes_epsilon(name: str) -> bool:
    """Whether the rule's behaviour depends on ε (and so is swept)."""
    return describe_rule(name).takes_epsilon


def check_rule_class(cls: object, where: str = "--rules") -> type[Rule]:
    """``cls`` if it is a usable rule class; else a :class:`BiteaskInputError` saying why."""
    label = getattr(cls, "__qualname__", repr(cls))
    if not isinstance(cls, type):
        raise BiteaskInputError(where, f"{label} is not a class")
    missing = [a for a in _REQUIRED if not hasattr(cls, a)]
    missing += [a for a in _ENGINE if not hasattr(cls, a)]
    if missing:
        raise BiteaskInputError(
            where,
            f"{label} is not a rule: it has no {', '.join(missing)} "
            "(subclass biteask.rules.Rule and set name, title and colour)",
        )
    for attribute in ("name", "title", "colour"):
        value = getattr(cls, attribute)
        if not isinstance(value, str) or not value:
            raise BiteaskInputError(
                where, f"{label}.{attribute} must be a non-empty string, got {value!r}"
            )
    if not callable(getattr(cls, "decide_many")):  # noqa: B009 (cls is not yet a Rule)
        raise BiteaskInputError(where, f"{label}.decide_many is not a method")
    rule = cast(type[Rule], cls)
    builtin = BUILTIN_RULES.get(rule.name)
    if builtin is not None and builtin is not rule:
        raise BiteaskInputError(
            where, f"{label} is named {rule.name!r}, the name of the built-in {builtin.__name__}"
        )
    return rule


def resolve_rule(spec: str | type, where: str = "--rules") -> type[Rule]:
    """The rule class ``spec`` names: a built-in name, a class, or ``module:Class``;
    any of them followed by ``+retry`` (:func:`~biteask.rules.retry.with_retry`).

    ``module`` is a dotted module name on the import path (or in the current
    directory), or the path of a ``.py`` file, loaded by its path under a name
    of its own (:func:`biteask.plugins.file_module`; worker processes get it
    through :class:`biteask.plugins.Portable`).

    >>> resolve_rule("rule_2").title, resolve_rule("biteask.rules:Rule1b").name
    ('RULE 2', 'rule_1b')
    """
    if isinstance(spec, str) and spec.strip().endswith(RETRY_SUFFIX):
        # NAME+retry: the rule NAME decides first attempts, every retry asks.
        base = resolve_rule(spec.strip()[: -len(RETRY_SUFFIX)], where)
        retry = with_retry(base)
        _RESOLVED[retry.name] = retry
        return retry
    if isinstance(spec, str):
        spec = spec.strip()
        if ":" not in spec:
            found = _rule_class(spec) or _plugin_rule(spec, where)
            if found is None:
                raise BiteaskInputError(
                    where,
                    f"unknown rule {spec!r}; expected some of "
                    f"{', '.join((*RULE_NAMES, *plugin_rule_names()))} "
                    "or module:Class",
                )
            return found
        cls = check_rule_class(_import_class(spec, where), where)
    else:
        cls = check_rule_class(spec, where)
    if cls.name not in BUILTIN_RULES:
        _RESOLVED[cls.name] = cls
    return cls


#: The entry-point group plugins register their rules in (``name = "module:Class"``).
ENTRY_POINT_GROUP = "biteask.rules"


def plugin_rule_names() -> tuple[str, ...]:
    """The names rules are registered under by installed plugins (entry points)."""
    return tuple(ep.name for ep in entry_points(group=ENTRY_POINT_GROUP))


def _plugin_rule(name: str, where: str) -> type[Rule] | None:
    """The rule class a plugin registers as ``name``, checked (None: no such plugin)."""
    for ep in entry_points(group=ENTRY_POINT_GROUP, name=name):
        try:
            loaded = ep.load()
        except (ImportError, AttributeError) as exc:
            raise BiteaskInputError(
                where, f"rule {name!r} is registered as {ep.value!r}, which cannot be loaded: {exc}"
            ) from None
        cls = check_rule_class(loaded, where)
        _RESOLVED[cls.name] = cls
        return cls
    return None


def _import_class(spec: str, where: str) -> object:
    module_name, _, class_name = spec.rpartition(":")
    if not module_name or not class_name:
        raise BiteaskInputError(where, f"{spec!r} is not module:Class")
    if module_name.endswith(".py"):
        # By its path, under a name of its own: never a module of the same stem.
        return load_file_object(module_name, class_name, where, "rule file")
    try:
        module = importlib.import_module(module_name)
    except ModuleNotFoundError as exc:
        if exc.name != module_name.partition(".")[0] or not _on_import_path(Path.cwd()):
            raise BiteaskInputError(where, f"cannot import {module_name!r}: {exc}") from None
        return _import_class(spec, where)
    try:
        return getattr(module, class_name)
    except AttributeError:
        raise BiteaskInputError(
            where, f"module {module_name!r} has no class {class_name!r}"
        ) from None


def _on_import_path(folder: Path) -> bool:
    """Put ``folder`` on the import path; False if it was there already."""
    if str(folder) in sys.path:
        return False
    sys.path.append(str(folder))
    return True


def make_rule(name: str, epsilon: float | None, intervals: ConfidenceIntervals | None) -> QueryRule:
    """Build a rule by name (built-in or resolved), with ε and, for Rules 1a/1b, intervals."""
    cls = _rule_class(name)
    if cls is None:
        raise ValueError(f"unknown rule {name!r}; expected one of {', '.join(RULE_NAMES)}")
    if issubclass(cls, Rule1a) and intervals is None:
        raise ValueError(f"{name} needs calibration intervals and epsilon")
    if tags_of(cls).takes_epsilon and epsilon is None:
        raise ValueError(f"{name} needs epsilon")
    if issubclass(cls, Rule1a):
        return cls(intervals, epsilon)
    return build_rule(cls, epsilon)


def _knob_type(cls: type[Rule], knob: str, value: float) -> float | int:
    """``value`` as an int when the knob's default is one (k = 3, not 3.0), else a float."""
    parameter = inspect.signature(cls.__init__).parameters.get(knob)
    default = None if parameter is None else parameter.default
    if isinstance(default, int) and not isinstance(default, bool) and float(value).is_integer():
        return int(value)
    return float(value)


def build_rule(cls: type[Rule], epsilon: float | None, alpha: AlphaSchedule | None = None) -> Rule:
    """``cls(epsilon=ε)`` for a rule that takes ε, ``cls(**{knob: epsilon})`` for a rule
    with its own knob (``epsilon`` then holds the knob's value), else ``cls()`` (not fitted).

    A rule with ``takes_alpha`` (the conformal rules) is given ``alpha=`` too
    when ``alpha`` is set.
    """
    factory: Callable[..., Rule] = cls
    options: dict[str, object] = {}
    tags = tags_of(cls)
    if tags.takes_epsilon:
        options["epsilon"] = epsilon
    elif tags.knob is not None and epsilon is not None:
        # ``epsilon`` is the value of the rule's own knob (None: its default).
        options[tags.knob] = _knob_type(cls, tags.knob, epsilon)
    if alpha is not None and tags.takes_alpha:
        options["alpha"] = alpha
    return factory(**options)
