"""The food catalog file, ``foods.toml`` (schema ``biteask.foods/1``).

::

    schema = "biteask.foods/1"
    actions = ["skewer", "scoop", "twirl"]   # optional; these are the default
    [foods.strawberry]
    action = "skewer"                        # one of `actions`
    aliases = ["strawberries"]               # optional: other spellings

Labels, actions and aliases are read normalised (:func:`normalise_token`), so
"Banana" and "banana" are one label, defined once.
"""

from __future__ import annotations

import re
from typing import Any

from pydantic import Field, ValidationInfo, field_validator, model_validator

from biteask.formats.base import FileModel, check_schema, fail, first_repeated

FOODS_SCHEMA = "biteask.foods/1"
DEFAULT_ACTIONS: tuple[str, ...] = ("skewer", "scoop", "twirl")


def normalise_token(text: str) -> str:
    """Lower-case, trim and squeeze whitespace and punctuation around a token."""
    text = text.strip().lower().replace("_", " ")
    text = re.sub(r"[^\w\s'-]", " ", text)
    return re.sub(r"\s+", " ", text).strip()


class FoodSpec(FileModel):
    """One ``[foods.<label>]`` table: the action that acquires the food, other spellings."""

    action: str
    aliases: list[str] = Field(default_factory=list)

    @field_validator("action")
    @classmethod
    def _normalised(cls, action: str) -> str:
        return normalise_token(action)


class FoodsFile(FileModel):
    """A whole ``foods.toml``: the action space and the foods, every label and alias unique."""

    schema_: str = Field(alias="schema")
    actions: list[str] = Field(default_factory=lambda: list(DEFAULT_ACTIONS))
    foods: dict[str, FoodSpec] = Field(default_factory=dict, validate_default=True)

    @model_validator(mode="before")
    @classmethod
    def _schema_first(cls, data: Any) -> Any:
        check_schema(data, FOODS_SCHEMA)
        return data

    @field_validator("actions")
    @classmethod
    def _action_space(cls, actions: list[str]) -> list[str]:
        if not actions or not all(a.strip() for a in actions):
            raise ValueError("must be a non-empty list of strings")
        normalised = [normalise_token(a) for a in actions]
        repeated = first_repeated(normalised)
        if repeated is not None:
            raise ValueError(f"lists {repeated!r} twice")
        return normalised

    @field_validator("foods")
    @classmethod
    def _catalog(cls, foods: dict[str, FoodSpec], info: ValidationInfo) -> dict[str, FoodSpec]:
        """Keyed by normalised label; each action in the action space; aliases unambiguous."""
        if not foods:
            raise ValueError("expected at least one [foods.<label>] table")
        actions = info.data.get("actions")
        by_label: dict[str, FoodSpec] = {}
        for raw_label, spec in foods.items():
            label = normalise_token(raw_label)
            # "Banana" and "banana" are one label once normalised; the second
            # table would silently replace the first.
            if label in by_label:
                fail((raw_label,), f"food {label!r} is defined twice")
            if actions is not None and spec.action not in actions:
                fail((raw_label, "action"), f"must be one of {list(actions)}, got {spec.action!r}")
            by_label[label] = spec
        _check_aliases(foods)
        return by_label

    def aliases(self) -> dict[str, str]:
        """Each normalised alias → the label it stands for."""
        return {
            normalise_token(alias): label
            for label, spec in self.foods.items()
            for alias in spec.aliases
        }


def _check_aliases(foods: dict[str, FoodSpec]) -> None:
    """No alias of two foods, and no alias that is another food's label."""
    labels = {normalise_token(raw): raw for raw in foods}
    owner: dict[str, str] = {}
    for raw_label, spec in foods.items():
        label = normalise_token(raw_label)
        for alias in spec.aliases:
            norm = normalise_token(alias)
            if owner.get(norm, label) != label:
                fail(
                    (raw_label, "aliases"),
                    f"alias {alias!r} is already an alias of {owner[norm]!r}",
                )
            # An alias that is another food's label would never be used
            # (labels are matched first): the catalog would not mean what it says.
            if norm in labels and norm != label:
                fail((raw_label, "aliases"), f"alias {alias!r} is the label of another food")
            owner[norm] = label
