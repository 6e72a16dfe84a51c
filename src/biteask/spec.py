"""What every layer names: the modules, the splits, the modes and the purposes of a sample.

The paper's pipeline has two modules. m1 (the food item detector) looks at a
plate image and names its food items from a label vocabulary; m2 (the
high-level action selector) is told one food label and picks the action that
acquires it. A :class:`Module` spec holds what differs between them, so no
layer branches on a module's name:

* its query type (what the person is asked when the robot asks about it),
* its answer space (the label vocabulary or the action space),
* how the ground truth of an item is read,
* what it sees from upstream (m2 sees the label m1 gave, or the person said),
* its prompt (the system instructions and the question of one request).

A third module (say, "is this bite ready") is one more :class:`Module`; a
pipeline read from a file (:func:`biteask.formats.modules.load_modules`) is a
tuple of them, checked by :func:`check_pipeline`.

>>> item = FoodItem("banana", "skewer")
>>> M2.upstream is M1, M1.truth(item), M2.truth(item)
(True, 'banana', 'skewer')
>>> module_named("m2") is M2
True
>>> Split("test") is Split.TEST, Split.TEST == "test"
(True, True)
"""

from __future__ import annotations

from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from enum import StrEnum
from itertools import pairwise
from typing import Any

from biteask.foods import FoodCatalog, FoodItem


class Split(StrEnum):
    """A dish's split: the calibration dishes fit the rules, the test dishes judge them."""

    CALIBRATION = "calibration"
    TEST = "test"


class Mode(StrEnum):
    """How a decision was simulated: one module alone, or the whole pipeline end to end."""

    MODULE = "module"
    END_TO_END = "end_to_end"


#: The split of the independent draw of the calibration dishes (``biteask.protocol.holdout``).
HOLDOUT_SPLIT = "holdout"
#: Words results use as keys beside module names: the modes and the splits. A module may
#: not take one (a module named "end_to_end" or "test" would be read as that key).
RESERVED_MODULE_NAMES: frozenset[str] = frozenset({*Mode, *Split, HOLDOUT_SPLIT})


@dataclass(frozen=True, order=True)
class Scope:
    """What a per-rule figure is about: one module, or every module together end to end.

    Result keys (first steps, frontiers) hold a Scope, never a bare string, so
    no module name can pass for the end-to-end scope. ``name`` is the word
    reports and study.json write (the module's name, or ``"end_to_end"``);
    scopes sort by it, as those words did.

    >>> Scope.of("m1") < END_TO_END, END_TO_END.name, Scope.of("end_to_end") == END_TO_END
    (False, 'end_to_end', False)
    """

    name: str
    end_to_end: bool = False

    @classmethod
    def of(cls, module: str | Module) -> Scope:
        """The scope of one module (by name or spec)."""
        return cls(module if isinstance(module, str) else module.name)

    def __str__(self) -> str:
        return self.name


#: The scope of every module together, end to end.
END_TO_END = Scope(Mode.END_TO_END.value, end_to_end=True)


class Purpose(StrEnum):
    """Why a sample is asked for: the calibration set (Section II-A) or the trials (IV-A)."""

    CALIBRATION = "calibration"
    SIMULATION = "simulation"


class QueryType(StrEnum):
    """What a question to the person is about (the workload model weighs them apart)."""

    LABEL = "label"
    ACTION = "action"
    CONFIRM = "confirm"


def _labels(catalog: FoodCatalog) -> tuple[str, ...]:
    return catalog.labels


def _actions(catalog: FoodCatalog) -> tuple[str, ...]:
    return catalog.actions


def _label_of(item: FoodItem) -> str:
    return item.label


def _action_of(item: FoodItem) -> str:
    return item.action


def _m1_prompt(catalog: FoodCatalog) -> str:
    vocab = ", ".join(catalog.labels)
    return (
        "You are the perception module of a robot that feeds a person. "
        "Look at the image of a plate of food and name every distinct kind of food item "
        "on it.\n"
        f"Use only labels from this list: {vocab}.\n"
        "Answer with one label per line, in lower case, each kind of food once, "
        "and nothing else: no numbering, no punctuation, no explanation."
    )


def _m1_question(_upstream: str | None) -> str:
    return "Which food items are on this plate?"


def _m2_prompt(catalog: FoodCatalog) -> str:
    actions = ", ".join(catalog.actions)
    return (
        "You are the action-selection module of a robot that feeds a person with a fork. "
        "Given an image of a plate and one food item on it, choose the high-level action "
        "that picks up a bite of that item.\n"
        f"Actions: {actions}.\n"
        "Answer with exactly one action, in lower case, and nothing else."
    )


def _m2_question(upstream: str | None) -> str:
    return f"Food item: {upstream}\nWhich action acquires it?"


@dataclass(frozen=True, eq=False)
class Module:
    """One foundation-model module of the pipeline, as a spec (compared by identity).

    ``space`` gives the answers it may give (a label vocabulary or an action
    space), ``truth`` the right answer for an item, ``upstream`` the module
    whose answer it is told (None: it sees only the image). ``per_item`` is
    True when one answer holds a ranked list per item it found on the plate
    (m1), False when it holds exactly one ranked list (m2). ``prompt`` builds
    the system instructions and ``question`` the question of one request.
    """

    name: str
    title: str
    query_type: QueryType
    space: Callable[[FoodCatalog], tuple[str, ...]] = field(repr=False)
    truth: Callable[[FoodItem], str] = field(repr=False)
    prompt: Callable[[FoodCatalog], str] = field(repr=False)
    question: Callable[[str | None], str] = field(repr=False)
    upstream: Module | None = None
    per_item: bool = False
    #: Parameters of the built-in simulator for this module (a module file may
    #: give them; None: the simulator's profile or its stated default).
    simulator: Mapping[str, float] | None = field(default=None, repr=False)
    #: The modules file and the position it was read from (None: built in).
    source: tuple[str, int] | None = field(default=None, repr=False)

    def __str__(self) -> str:
        return self.name

    def __reduce__(self) -> tuple[Any, tuple[Any, ...]]:
        # Pickled by reference, never by value: a worker process gets the very
        # spec (m1 is M1, compared by identity), and a module read from a file
        # is read again from it there (its functions are closures).
        if self.source is not None:
            return (_module_from_file, self.source)
        if any(self is m for m in MODULES):
            return (module_named, (self.name,))
        raise TypeError(f"module {self.name} was not read from a file: it cannot be pickled")


#: m1, the food item detector: names the items on the plate.
M1 = Module(
    "m1",
    "food item detector m1",
    QueryType.LABEL,
    space=_labels,
    truth=_label_of,
    prompt=_m1_prompt,
    question=_m1_question,
    per_item=True,
)
#: m2, the high-level action selector: picks the action for the label m1 gave.
M2 = Module(
    "m2",
    "high-level action selector m2",
    QueryType.ACTION,
    space=_actions,
    truth=_action_of,
    prompt=_m2_prompt,
    question=_m2_question,
    upstream=M1,
)
#: The pipeline, upstream first.
MODULES: tuple[Module, ...] = (M1, M2)


def module_named(name: str | Module, modules: tuple[Module, ...] = MODULES) -> Module:
    """The module called ``name`` (a spec passes through); ValueError names the known ones."""
    if isinstance(name, Module):
        return name
    for module in modules:
        if module.name == name:
            return module
    known = ", ".join(m.name for m in modules)
    raise ValueError(f"unknown module {name!r}; expected one of {known}")


def _module_from_file(path: str, index: int) -> Module:
    """Module ``index`` of the modules file ``path`` (read once per process)."""
    from biteask.formats.modules import cached_modules

    return cached_modules(path)[index]


def check_pipeline(modules: tuple[Module, ...]) -> None:
    """Refuse a pipeline the protocol cannot run (ValueError saying why).

    A pipeline is a chain, upstream first: its first module names the items on
    the plate (``per_item``, m1) and sees only the image; every later module is
    told the answer of the module just before it, and names are unique.
    """
    if not modules:
        raise ValueError("a pipeline needs at least one module")
    names = [m.name for m in modules]
    for name in names:
        if name in RESERVED_MODULE_NAMES:
            raise ValueError(
                f"a module may not be named {name!r}: results use it as a key "
                f"(reserved: {', '.join(sorted(RESERVED_MODULE_NAMES))})"
            )
        if names.count(name) > 1:
            raise ValueError(f"module {name!r} appears twice in the pipeline")
    first = modules[0]
    if not first.per_item or first.upstream is not None:
        raise ValueError(
            f"the first module ({first.name}) must name the plate's items (as m1 does)"
        )
    for before, module in pairwise(modules):
        if module.per_item:
            raise ValueError(f"only the first module may name the plate's items, not {module.name}")
        if module.upstream is not before:
            upstream = module.upstream.name if module.upstream else "nothing"
            raise ValueError(
                f"module {module.name} is told {upstream}'s answer, but follows {before.name}"
            )
