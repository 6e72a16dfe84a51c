"""The dishes file, ``dishes.toml`` (schema ``biteask.dishes/1``), checked against a food catalog.

::

    schema = "biteask.dishes/1"
    [[dishes]]
    name = "strawberry_oatmeal"          # unique
    split = "calibration"                # or "test"
    description = "…"                    # optional
    items = ["strawberry", {label = "oatmeal", action = "scoop"}]

An item is a catalog food (any spelling the catalog knows), or a table that
also overrides the catalog's action for this dish. Validating needs the
catalog: ``DishesFile.model_validate(data, context={"catalog": catalog})``.
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Annotated, Any, Literal

from pydantic import BeforeValidator, Field, ValidationInfo, field_validator, model_validator

from biteask.formats.base import FileModel, check_schema, fail
from biteask.formats.foods import normalise_token

if TYPE_CHECKING:
    from biteask.foods import FoodCatalog

DISHES_SCHEMA = "biteask.dishes/1"
SPLITS: tuple[str, ...] = ("calibration", "test")


def _a_split(split: Any) -> Any:
    # Before pydantic's own check, whose message would not show the value given.
    if split not in SPLITS:
        raise ValueError(f"must be one of {SPLITS}, got {split!r}")
    return split


def _catalog(info: ValidationInfo) -> FoodCatalog:
    catalog: FoodCatalog | None = (info.context or {}).get("catalog")
    if catalog is None:
        raise TypeError('dishes are validated against a catalog: context={"catalog": …}')
    return catalog


def _item_table(raw: Any) -> Any:
    """A bare label is the table ``{label = …}``."""
    if isinstance(raw, str):
        return {"label": raw}
    if not isinstance(raw, dict):
        raise ValueError(f"expected a food label string or a {{label, action}} table, got {raw!r}")
    return raw


class DishItem(FileModel):
    """One item of a dish: a catalog label and its action (validated: both canonical)."""

    label: str
    action: str | None = None


class DishSpec(FileModel):
    """One ``[[dishes]]`` table; its items are canonical catalog foods, each listed once."""

    name: str
    split: Annotated[Literal["calibration", "test"], BeforeValidator(_a_split)]
    description: str = ""
    items: list[Annotated[DishItem, BeforeValidator(_item_table)]]

    @field_validator("name")
    @classmethod
    def _named(cls, name: str) -> str:
        if not name.strip():
            raise ValueError("must be a non-empty string")
        return name

    @field_validator("items")
    @classmethod
    def _catalog_foods(cls, items: list[DishItem], info: ValidationInfo) -> list[DishItem]:
        """Each label and action made canonical; a food listed twice is an error."""
        if not items:
            raise ValueError("must be a non-empty list")
        catalog = _catalog(info)
        # The dish's name, when it is valid, says which dish an index is in.
        dish = f" of dish {info.data['name']!r}" if "name" in info.data else ""
        out: list[DishItem] = []
        for index, item in enumerate(items):
            label = catalog.canonical_label(item.label)
            if label is None:
                fail(
                    (index,),
                    f"unknown food {item.label!r}{dish}; add it to the food catalog (--foods)",
                )
            action = catalog.action_of(label)
            if item.action is not None:
                action = normalise_token(item.action)
                if action not in catalog.actions:
                    fail(
                        (index, "action"),
                        f"must be one of {catalog.actions}, got {item.action!r}",
                    )
            if label in [i.label for i in out]:
                fail(
                    (index,),
                    f"food {label!r} is listed twice; each food is one item{dish}",
                )
            out.append(DishItem(label=label, action=action))
        return out


class DishesFile(FileModel):
    """A whole ``dishes.toml``: at least one dish, each name used once."""

    schema_: str = Field(alias="schema")
    dishes: list[DishSpec] = Field(default_factory=list, validate_default=True)

    @model_validator(mode="before")
    @classmethod
    def _schema_first(cls, data: Any) -> Any:
        check_schema(data, DISHES_SCHEMA)
        return data

    @field_validator("dishes")
    @classmethod
    def _unique_names(cls, dishes: list[DishSpec]) -> list[DishSpec]:
        if not dishes:
            raise ValueError("expected at least one [[dishes]] table")
        seen: set[str] = set()
        for index, dish in enumerate(dishes):
            if dish.name in seen:
                fail((index, "name"), f"dish name {dish.name!r} is used twice")
            seen.add(dish.name)
        return dishes
