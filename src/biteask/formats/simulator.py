"""The simulator profile, ``simulator.toml`` (schema ``biteask.simulator/3``, and /2 still read).

What ``--sim-profile`` reads and ``biteask fit-simulator`` writes; the
generative model behind each number is documented in the built-in file and
in :mod:`biteask.backends.simulated.backend`. Schema /3 adds ``error_gain`` (the
error's lead grows with how far the latent is past the boundary, so the
confidence has no jump there) and an optional ``name`` and ``description``;
a /2 file keeps its meaning (an error's lead does not depend on the latent).
Validating needs the food catalog:
``SimulatorFile.model_validate(data, context={"catalog": catalog, "builtin": False})``.
Every food and confusable must be a catalog food, except in the built-in
profile (``builtin``), which covers the built-in catalog: with a smaller
``--foods`` catalog, its other foods are skipped. An optional ``[execution]``
table (``[execution.actions]``, ``[execution.foods]``) gives the robot's
success probability of a right bite (:mod:`biteask.robot.execution`), and its
optional ``[execution.report]`` the noise of the robot's food-on-fork report
(:mod:`biteask.robot.fork_report`).

A profile may start from a built-in one: a top-level ``base = "NAME"``
(:func:`lay_over_base`). Every table of the base the file does not give is
the base's, whole; a table the file gives (``[m1]``, ``[m2]``, ``[clutter]``,
``[foods]``, ``[execution]``) replaces the base's table of that name, whole
(no merge inside a table); ``schema``, ``name`` and ``description`` are the
file's own, and ``schema`` must be the base's. A base is a built-in profile
without a base of its own (no chains). Tables taken from a built-in base are
checked as the built-in's are (``context["inherited"]``, their names): a
smaller ``--foods`` catalog skips their other foods.
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import TYPE_CHECKING, Annotated, Any

from pydantic import AfterValidator, Field, ValidationInfo, field_validator, model_validator

from biteask.formats.base import FileModel, Finite, fail

if TYPE_CHECKING:
    from biteask.foods import FoodCatalog

SIMULATOR_SCHEMA = "biteask.simulator/3"
#: The previous schema, still read (its errors lead by ``error_margin`` alone).
SIMULATOR_SCHEMA_2 = "biteask.simulator/2"
SCHEMAS = (SIMULATOR_SCHEMA, SIMULATOR_SCHEMA_2)
#: Candidates per m1 detection before the top-5 cut: the true label, up to
#: three confusables and two distractors.
MAX_CONFUSABLE = 3
_OLD_SCHEMA = (
    'schema "biteask.simulator/1" predates systematic errors: add `error_margin`, '
    "`error_gain` and `error_noise` to [m1] and [m2], move [clutter] to [clutter.m1] / "
    "[clutter.m2], and "
    f'set `schema = "{SIMULATOR_SCHEMA}"` (see the built-in simulator.toml)'
)


def _positive(why: str) -> AfterValidator:
    def check(value: float) -> float:
        if value <= 0:
            raise ValueError(f"must be > 0{why}, got {value}")
        return value

    return AfterValidator(check)


def _spread(value: float) -> float:
    if value < 0:
        raise ValueError(f"must be >= 0 (it is a standard deviation), got {value}")
    return value


Spread = Annotated[Finite, AfterValidator(_spread)]


class ModuleSpec2(FileModel):
    """``[m1]`` or ``[m2]`` of a /2 file: a systematic error leads by ``error_margin``."""

    margin: Finite
    temperature: Annotated[Finite, _positive("")]
    call_noise: Spread
    image_noise: Spread
    rest: Finite
    error_margin: Annotated[Finite, _positive(" (a systematic error leads)")]
    error_noise: Spread

    @property
    def error_gain(self) -> float:
        """/2 has no gain: the lead does not grow with the latent."""
        return 0.0

    @property
    def right_margin(self) -> float:
        """/2 has no right margin: a right answer leads by ``u``."""
        return 0.0


def _non_negative(value: float) -> float:
    if value < 0:
        raise ValueError(f"must be >= 0, got {value}")
    return value


class ModuleSpec(FileModel):
    """``[m1]`` or ``[m2]``: the generative parameters of one simulated module.

    A systematic error leads by ``(error_margin + error_gain · (−u)) ·
    exp(error_noise · z′)`` and a right answer by ``right_margin + u``: with
    both margins 0 the confidence is continuous in the latent ``u`` at the
    boundary.
    """

    margin: Finite
    temperature: Annotated[Finite, _positive("")]
    call_noise: Spread
    image_noise: Spread
    rest: Finite
    error_margin: Annotated[Finite, AfterValidator(_non_negative)]
    error_gain: Annotated[Finite, AfterValidator(_non_negative)]
    error_noise: Spread
    right_margin: Annotated[Finite, AfterValidator(_non_negative)] = 0.0

    @model_validator(mode="after")
    def _errors_lead(self) -> ModuleSpec:
        if self.error_margin + self.error_gain <= 0:
            fail(
                ("error_gain",),
                "error_margin and error_gain are both 0: a systematic error must lead",
            )
        return self


class ClutterSpec(FileModel):
    """``[clutter.m1]`` and ``[clutter.m2]``: a dish's extra difficulty per module."""

    m1: dict[str, Finite] = Field(default_factory=dict)
    m2: dict[str, Finite] = Field(default_factory=dict)


class FoodProfileSpec(FileModel):
    """``[foods.<label>]``: a food's difficulty per module, its confusables, m2's wrong action."""

    m1: Finite = 0.0
    m2: Finite = 0.0
    confusable: list[str] = Field(default_factory=list)
    wrong_action: str | None = None

    @field_validator("confusable")
    @classmethod
    def _few(cls, confusable: list[str]) -> list[str]:
        if len(confusable) > MAX_CONFUSABLE:
            raise ValueError(f"must list at most {MAX_CONFUSABLE} foods, got {len(confusable)}")
        return confusable


def lenient(context: Mapping[str, Any], table: str) -> bool:
    """Whether ``table`` comes from a built-in profile (its file, or a built-in ``base``).

    A built-in covers the built-in catalog: its foods outside a smaller
    ``--foods`` catalog are skipped, not errors.
    """
    return bool(context.get("builtin", False)) or table in context.get("inherited", ())


#: The top-level keys a profile with a ``base`` never takes from the base.
OWN_KEYS = ("schema", "name", "description")


def lay_over_base(
    data: Mapping[str, Any], base: Mapping[str, Any]
) -> tuple[dict[str, Any], frozenset[str]]:
    """A profile's parsed ``data`` laid over its (parsed) ``base``; and the tables taken from it.

    Each top-level key of ``data`` but ``base`` wins whole over the base's of
    that name; the base's other keys are taken, but for :data:`OWN_KEYS`.
    """
    taken = {k: v for k, v in base.items() if k not in OWN_KEYS and k not in data}
    merged = {**taken, **{k: v for k, v in data.items() if k != "base"}}
    return merged, frozenset(taken)


def _probability(value: float) -> float:
    if not 0.0 <= value <= 1.0:
        raise ValueError(f"must be a probability in [0, 1], got {value}")
    return value


Probability = Annotated[Finite, AfterValidator(_probability)]


def _open_unit(value: float) -> float:
    if not 0.0 < value < 1.0:
        raise ValueError(f"must be in (0, 1), got {value}")
    return value


class ReportSpec(FileModel):
    """``[execution.report]``: the food-on-fork report's noise (:mod:`biteask.robot.fork_report`).

    ``accuracy`` is the detector's mean report given food on the fork (in (0,
    1)), ``concentration`` how tightly its reports gather (> 0), and
    ``wrong_item_on_fork`` the chance a failed bite on a wrong label still
    holds that wrong item.
    """

    accuracy: Annotated[Finite, AfterValidator(_open_unit)] = 0.8
    concentration: Annotated[Finite, _positive("")] = 6.0
    wrong_item_on_fork: Probability = 0.5


class ExecutionSpec(FileModel):
    """``[execution]``: how often a right bite is acquired (:mod:`biteask.robot.execution`).

    ``actions`` maps an action of the catalog to its success probability,
    ``foods`` a catalog food to its own (it wins over its action's).
    """

    actions: dict[str, Probability] = Field(default_factory=dict)
    foods: dict[str, Probability] = Field(default_factory=dict)
    #: Optional: the robot's food-on-fork report (absent: the robot reports nothing).
    report: ReportSpec | None = None

    @field_validator("actions")
    @classmethod
    def _known_actions(cls, actions: dict[str, float], info: ValidationInfo) -> dict[str, float]:
        catalog: FoodCatalog = (info.context or {})["catalog"]
        for action in actions:
            if action not in catalog.actions:
                known = ", ".join(catalog.actions)
                fail((action,), f"unknown action {action!r}; expected one of {known}")
        return actions

    @field_validator("foods")
    @classmethod
    def _known_foods(cls, foods: dict[str, float], info: ValidationInfo) -> dict[str, float]:
        context = info.context or {}
        catalog: FoodCatalog = context["catalog"]
        out: dict[str, float] = {}
        for label, p in foods.items():
            canonical = catalog.canonical_label(label)
            if canonical is None and lenient(context, "execution"):
                continue  # as [foods]: a smaller --foods catalog has fewer foods
            if canonical is None:
                fail((label,), f"food {label!r} is not in the food catalog")
            if canonical in out:
                fail((label,), f"food {canonical!r} is given twice")
            out[canonical] = p
        return out


class SimulatorFile(FileModel):
    """A whole simulator profile; ``foods`` keyed by catalog label once validated."""

    schema_: str = Field(alias="schema")
    #: A short name and one sentence saying what the profile is (reports print them).
    name: str = ""
    description: str = ""
    m1: ModuleSpec
    m2: ModuleSpec
    clutter: ClutterSpec = Field(default_factory=ClutterSpec)
    foods: dict[str, FoodProfileSpec] = Field(default_factory=dict)
    #: Optional: the robot's execution success (absent: a right bite always lands).
    execution: ExecutionSpec | None = None

    @model_validator(mode="before")
    @classmethod
    def _schema_first(cls, data: Any) -> Any:
        check_simulator_schema(data, SIMULATOR_SCHEMA)
        return data

    @field_validator("foods")
    @classmethod
    def _catalog_foods(
        cls, foods: dict[str, FoodProfileSpec], info: ValidationInfo
    ) -> dict[str, FoodProfileSpec]:
        context = info.context or {}
        catalog: FoodCatalog = context["catalog"]
        builtin = lenient(context, "foods")
        out: dict[str, FoodProfileSpec] = {}
        for label, spec in foods.items():
            canonical = catalog.canonical_label(label)
            if canonical is None and builtin:
                # The built-in profile covers the built-in catalog; a smaller
                # catalog (--foods) simply has fewer foods to describe.
                continue
            if canonical is None:
                fail((label,), f"food {label!r} is not in the food catalog")
            if canonical in out:
                fail((label,), f"food {canonical!r} is described twice")
            if spec.wrong_action is not None and spec.wrong_action not in catalog.actions:
                fail(
                    (label, "wrong_action"),
                    f"must be one of {catalog.actions}, got {spec.wrong_action!r}",
                )
            confusable = _confusables(catalog, label, canonical, spec, builtin)
            out[canonical] = spec.model_copy(update={"confusable": confusable})
        return out


class SimulatorFile2(SimulatorFile):
    """A /2 profile: the same tables, errors that lead by ``error_margin`` alone."""

    m1: ModuleSpec2  # type: ignore[assignment]
    m2: ModuleSpec2  # type: ignore[assignment]

    @model_validator(mode="before")
    @classmethod
    def _schema_first(cls, data: Any) -> Any:
        check_simulator_schema(data, SIMULATOR_SCHEMA_2)
        return data


def file_model(data: Any) -> type[SimulatorFile]:
    """The model a parsed profile is validated with, by its ``schema`` (/3 unless it says /2)."""
    if isinstance(data, dict) and data.get("schema") == SIMULATOR_SCHEMA_2:
        return SimulatorFile2
    return SimulatorFile


def check_simulator_schema(data: Any, expected: str) -> None:
    """The ``schema`` line first: /1 gets its migration, anything unknown the expected line."""
    if isinstance(data, dict) and data.get("schema") == "biteask.simulator/1":
        fail(("schema",), _OLD_SCHEMA)
    if isinstance(data, dict) and data.get("schema") != expected:
        fail(("schema",), f'expected `schema = "{SIMULATOR_SCHEMA}"` at the top')


def _confusables(
    catalog: FoodCatalog, key: str, food: str, spec: FoodProfileSpec, builtin: bool
) -> list[str]:
    """``[foods.<key>]``'s confusables as labels of other catalog foods, each once.

    In the built-in profile, a confusable the catalog lacks is skipped.
    """
    mapped: list[str] = []
    for other in spec.confusable:
        label = catalog.canonical_label(other)
        if label is None and builtin:
            continue
        if label is None or label == food or label in mapped:
            fail(
                (key, "confusable"),
                f"{other!r} is not another catalog food (or is repeated)",
            )
        mapped.append(label)
    return mapped
