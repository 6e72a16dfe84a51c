"""The modules file (schema ``biteask.modules/1``): the pipeline as data.

::

    schema = "biteask.modules/1"
    [[modules]]
    builtin = "m1"                       # the paper's food item detector
    [[modules]]
    builtin = "m2"                       # the paper's action selector
    [[modules]]
    name = "m3"
    title = "bite size selector m3"
    query_type = "action"                # label, action or confirm (the workload model's)
    upstream = "m2"                      # told this module's answer (the one just before)
    answers = ["small", "medium", "large"]
    prompt = "… Answer with one of: {answers}."
    question = "Action: {upstream}\\nWhich bite size?"
    [modules.truth]                      # the right answer, per catalog food
    default = "medium"                   # optional: foods not listed
    by_food = {banana = "large", rice = "small"}
    [modules.simulator]                  # optional: the built-in simulator's parameters
    margin = 1.6                         # (any field of a simulator profile's [m2] table)

The modules run in the order written; the first must be ``m1`` (it names the
plate's items), and each later one is told the answer of the one before it.
``truth`` may instead be ``{field = "label"}`` or ``{field = "action"}``: the
item's own label or action. A food of ``by_food`` must be in the catalog, and
without ``default`` every catalog food must be listed.
:func:`load_modules` returns the pipeline as :class:`~biteask.spec.Module` specs.
"""

from __future__ import annotations

import functools
from collections.abc import Mapping
from pathlib import Path
from typing import TYPE_CHECKING, Any, Literal

from pydantic import Field, ValidationInfo, model_validator

from biteask.errors import BiteaskInputError
from biteask.formats.base import FileModel, check_schema, fail, read_toml, validate_file
from biteask.formats.simulator import ModuleSpec
from biteask.spec import M1, M2, RESERVED_MODULE_NAMES, Module, QueryType, check_pipeline

if TYPE_CHECKING:
    from biteask.foods import FoodCatalog, FoodItem

MODULES_SCHEMA = "biteask.modules/1"
BUILTIN_MODULES: dict[str, Module] = {M1.name: M1, M2.name: M2}


class TruthSpec(FileModel):
    """How a module's right answer is read: an item field, or a table per food."""

    field: Literal["label", "action"] | None = None
    by_food: dict[str, str] | None = None
    default: str | None = None

    @model_validator(mode="after")
    def _one_source(self) -> TruthSpec:
        if (self.field is None) == (self.by_food is None and self.default is None):
            fail((), "give either `field` or `by_food` (and/or `default`), not both or neither")
        return self


class ModuleEntry(FileModel):
    """One ``[[modules]]`` table: a built-in module, or a module described in full."""

    builtin: str | None = None
    name: str | None = None
    title: str | None = None
    query_type: QueryType | None = None
    upstream: str | None = None
    answers: list[str] | None = None
    prompt: str | None = None
    question: str | None = None
    truth: TruthSpec | None = None
    simulator: ModuleSpec | None = None

    @model_validator(mode="after")
    def _complete(self) -> ModuleEntry:
        if self.builtin is not None:
            if self.builtin not in BUILTIN_MODULES:
                known = ", ".join(BUILTIN_MODULES)
                fail(("builtin",), f"unknown built-in module {self.builtin!r}; expected {known}")
            given = [k for k, v in self if v is not None and k != "builtin"]
            if given:
                fail((given[0],), "a built-in module takes no other field")
            return self
        for key in ("name", "title", "query_type", "upstream", "answers", "question", "truth"):
            if getattr(self, key) is None:
                fail((key,), "missing (a module that is not `builtin` needs it)")
        answers = self.answers or []
        if not answers or len(set(answers)) != len(answers):
            fail(("answers",), f"must be a non-empty list of distinct answers, got {answers}")
        truth = self.truth
        assert truth is not None
        for food, answer in (truth.by_food or {}).items():
            if answer not in answers:
                fail(("truth", "by_food", food), f"{answer!r} is not one of the answers {answers}")
        if truth.default is not None and truth.default not in answers:
            fail(("truth", "default"), f"{truth.default!r} is not one of the answers {answers}")
        return self


class ModulesFile(FileModel):
    """The whole modules file."""

    schema_: str = Field(alias="schema")
    modules: list[ModuleEntry]

    @model_validator(mode="before")
    @classmethod
    def _schema_first(cls, data: Any) -> Any:
        check_schema(data, MODULES_SCHEMA)
        return data

    @model_validator(mode="after")
    def _names(self, info: ValidationInfo) -> ModulesFile:
        catalog: FoodCatalog | None = (info.context or {}).get("catalog")
        seen: list[str] = []
        for k, entry in enumerate(self.modules):
            name = entry.builtin or entry.name or ""
            if name in seen:
                fail(("modules", k, "name"), f"module {name!r} appears twice")
            if name in RESERVED_MODULE_NAMES:
                reserved = ", ".join(sorted(RESERVED_MODULE_NAMES))
                fail(
                    ("modules", k, "name"), f"{name!r} is reserved (results use {reserved} as keys)"
                )
            if entry.builtin is None and name in BUILTIN_MODULES:
                fail(("modules", k, "name"), f"{name!r} is a built-in module's name")
            if entry.builtin is None and entry.upstream not in seen:
                fail(("modules", k, "upstream"), f"{entry.upstream!r} is not an earlier module")
            if catalog is not None and entry.truth is not None:
                _check_foods(entry.truth, catalog, ("modules", k, "truth"))
            seen.append(name)
        return self


def _check_foods(truth: TruthSpec, catalog: FoodCatalog, loc: tuple[str | int, ...]) -> None:
    """Every food of ``by_food`` is the catalog's; without a default, every food has a truth."""
    if truth.field is not None:
        return
    table = truth.by_food or {}
    for food in table:
        if food not in catalog.food_actions:
            fail((*loc, "by_food", food), "is not a food of the catalog")
    missing = [label for label in catalog.labels if label not in table]
    if truth.default is None and missing:
        fail((*loc, "by_food"), f"has no answer for {missing[0]!r} (list it, or give `default`)")


def load_modules(path: Path | str, catalog: FoodCatalog | None = None) -> tuple[Module, ...]:
    """The pipeline a modules file describes, upstream first (checked against ``catalog``).

    A problem is a :class:`~biteask.errors.BiteaskInputError` naming the file
    and the field.
    """
    file_path = Path(path)
    if not file_path.is_file():
        raise BiteaskInputError("--modules", f"{str(path)!r} is not an existing TOML file")
    data, where = read_toml(file_path, "")
    context = {"catalog": catalog} if catalog is not None else None
    file = validate_file(ModulesFile, data, where, context)
    built: list[Module] = []
    for k, entry in enumerate(file.modules):
        built.append(_module_of(entry, {m.name: m for m in built}, (str(file_path.resolve()), k)))
    modules = tuple(built)
    try:
        check_pipeline(modules)
    except ValueError as exc:
        raise BiteaskInputError(where, f"field `modules`: {exc}") from None
    return modules


@functools.cache
def cached_modules(path: str) -> tuple[Module, ...]:
    """:func:`load_modules` of ``path``, read once per process (how a pickled module is read)."""
    return load_modules(path)


def _module_of(
    entry: ModuleEntry, earlier: Mapping[str, Module], source: tuple[str, int]
) -> Module:
    """The spec of one validated entry (its upstream among the ``earlier`` ones)."""
    if entry.builtin is not None:
        return BUILTIN_MODULES[entry.builtin]
    assert entry.name and entry.title and entry.query_type and entry.truth
    assert entry.answers and entry.question and entry.upstream
    answers = tuple(entry.answers)
    template, prompt = entry.question, entry.prompt or _default_prompt(entry.title)
    return Module(
        entry.name,
        entry.title,
        entry.query_type,
        space=lambda _catalog: answers,
        truth=_truth_reader(entry.truth),
        prompt=lambda _catalog: prompt.replace("{answers}", ", ".join(answers)),
        question=lambda upstream: template.replace("{upstream}", str(upstream)),
        upstream=earlier[entry.upstream],
        source=source,
        simulator=None if entry.simulator is None else entry.simulator.model_dump(),
    )


def _default_prompt(title: str) -> str:
    return (
        f"You are the {title} of a robot that feeds a person. "
        "Answer with exactly one of: {answers}, in lower case, and nothing else."
    )


def _truth_reader(truth: TruthSpec) -> Any:
    """The function giving an item's right answer under ``truth``."""
    if truth.field == "label":
        return lambda item: item.label
    if truth.field == "action":
        return lambda item: item.action
    table, default = dict(truth.by_food or {}), truth.default

    def by_food(item: FoodItem) -> str:
        answer = table.get(item.label, default)
        if answer is None:
            raise BiteaskInputError("modules file", f"no truth for food {item.label!r}")
        return answer

    return by_food
