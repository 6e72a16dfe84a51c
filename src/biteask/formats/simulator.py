"""The simulator profile, ``simulator.toml`` (schema ``biteask.simulator/2``).

What ``--sim-profile`` reads and ``biteask fit-simulator`` writes; the
generative model behind each number is documented in the built-in file and
in :mod:`biteask.backends.simulated`. Validating needs the food catalog:
``SimulatorFile.model_validate(data, context={"catalog": catalog, "builtin": False})``.
Every food and confusable must be a catalog food, except in the built-in
profile (``builtin``), which covers the built-in catalog: with a smaller
``--foods`` catalog, its other foods are skipped.
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Annotated, Any

from pydantic import AfterValidator, Field, ValidationInfo, field_validator, model_validator

from biteask.formats.base import FileModel, Finite, fail

if TYPE_CHECKING:
    from biteask.foods import FoodCatalog

SIMULATOR_SCHEMA = "biteask.simulator/2"
#: Candidates per m1 detection before the top-5 cut: the true label, up to
#: three confusables and two distractors.
MAX_CONFUSABLE = 3
_OLD_SCHEMA = (
    'schema "biteask.simulator/1" predates systematic errors: add `error_margin` and '
    "`error_noise` to [m1] and [m2], move [clutter] to [clutter.m1] / [clutter.m2], and "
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


class ModuleSpec(FileModel):
    """``[m1]`` or ``[m2]``: the generative parameters of one simulated module."""

    margin: Finite
    temperature: Annotated[Finite, _positive("")]
    call_noise: Spread
    image_noise: Spread
    rest: Finite
    error_margin: Annotated[Finite, _positive(" (a systematic error leads)")]
    error_noise: Spread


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


class SimulatorFile(FileModel):
    """A whole simulator profile; ``foods`` keyed by catalog label once validated."""

    schema_: str = Field(alias="schema")
    m1: ModuleSpec
    m2: ModuleSpec
    clutter: ClutterSpec = Field(default_factory=ClutterSpec)
    foods: dict[str, FoodProfileSpec] = Field(default_factory=dict)

    @model_validator(mode="before")
    @classmethod
    def _schema_first(cls, data: Any) -> Any:
        if isinstance(data, dict) and data.get("schema") == "biteask.simulator/1":
            fail(("schema",), _OLD_SCHEMA)
        if isinstance(data, dict) and data.get("schema") != SIMULATOR_SCHEMA:
            fail(("schema",), f'expected `schema = "{SIMULATOR_SCHEMA}"` at the top')
        return data

    @field_validator("foods")
    @classmethod
    def _catalog_foods(
        cls, foods: dict[str, FoodProfileSpec], info: ValidationInfo
    ) -> dict[str, FoodProfileSpec]:
        context = info.context or {}
        catalog: FoodCatalog = context["catalog"]
        builtin = bool(context.get("builtin", False))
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
