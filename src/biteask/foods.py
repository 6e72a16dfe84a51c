"""Food items, the action space, plate images and dishes.

The built-in catalog (``biteask/data/foods.toml``) and dishes
(``biteask/data/dishes.toml``) are the paper's; both are plain TOML files a
user can copy, edit and pass back with ``--foods`` / ``--dishes``.

A *dish* is eaten one item at a time. Its plate images form a sequence: the
image for step k shows the items not yet eaten and names one *target* item,
the one the robot acquires at that step (Section IV-A).
"""

from __future__ import annotations

import hashlib
import re
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Literal

from biteask.formats.base import read_toml, validate_file
from biteask.formats.dishes import DishesFile
from biteask.formats.foods import DEFAULT_ACTIONS, FoodsFile, normalise_token

__all__ = [
    "DEFAULT_ACTIONS",
    "SPLITS",
    "Dish",
    "FoodCatalog",
    "FoodItem",
    "PlateImage",
    "Split",
    "default_catalog",
    "instance_id",
    "load_catalog",
    "load_dishes",
    "normalise_token",
    "read_toml",
    "split_dishes",
    "virtual_images",
]

Split = Literal["calibration", "test"]
SPLITS: tuple[Split, ...] = ("calibration", "test")


@dataclass(frozen=True, slots=True)
class FoodItem:
    """One food item on a plate: its ground-truth label and high-level action."""

    label: str
    action: str


@dataclass(frozen=True)
class FoodCatalog:
    """The label vocabulary (with each label's action) and the action space."""

    actions: tuple[str, ...]
    food_actions: Mapping[str, str]
    aliases: Mapping[str, str] = field(default_factory=dict)

    def __post_init__(self) -> None:
        if not self.actions:
            raise ValueError("the action space must hold at least one action")
        for label, action in self.food_actions.items():
            if action not in self.actions:
                raise ValueError(f"food {label!r} has action {action!r}, not in {self.actions}")

    @property
    def labels(self) -> tuple[str, ...]:
        """All labels, in catalog order."""
        return tuple(self.food_actions)

    def action_of(self, label: str) -> str:
        """The high-level action that acquires ``label``."""
        try:
            return self.food_actions[label]
        except KeyError:
            raise KeyError(f"unknown food label {label!r}") from None

    def canonical_label(self, text: str) -> str | None:
        """Map a model's spelling of a food to a catalog label, or ``None``.

        Tries the label itself, its listed aliases, then simple English plural
        forms ("grapes" → "grape", "tomatoes" → "tomato").

        >>> default_catalog().canonical_label("Fettucine")
        'fettuccine'
        """
        norm = normalise_token(text)
        for candidate in _singular_forms(norm):
            if candidate in self.food_actions:
                return candidate
            if candidate in self.aliases:
                return self.aliases[candidate]
        return None

    def canonical_action(self, text: str) -> str | None:
        """Map a model's spelling of an action ("Skewering", "scoop.") to the action space."""
        norm = normalise_token(text)
        for action in self.actions:
            if norm == action or norm.startswith(action) or norm == action + "ing":
                return action
        # "skewering" → "skewer", "twirling" → "twirl"
        stem = re.sub(r"(ing|ed|s)$", "", norm)
        return stem if stem in self.actions else None

    def item(self, label: str, action: str | None = None) -> FoodItem:
        """A :class:`FoodItem` for ``label`` with the catalog's (or the given) action."""
        return FoodItem(label, action if action is not None else self.action_of(label))


def _singular_forms(norm: str) -> Iterable[str]:
    yield norm
    if norm.endswith("ies"):
        yield norm[:-3] + "y"
    if norm.endswith("es"):
        yield norm[:-2]
    if norm.endswith("s"):
        yield norm[:-1]


def instance_id(image_id: str, target_label: str) -> str:
    """The id of one instance: a plate image and the target item it is about.

    >>> instance_id("dessert/step-1", "banana")
    'dessert/step-1#banana'
    >>> split_instance_id(instance_id("dessert/step-1", "banana"))
    ('dessert/step-1', 'banana')
    """
    return f"{image_id}#{target_label}"


def split_instance_id(instance: str) -> tuple[str, str]:
    """(image id, target label) of an instance id made by :func:`instance_id`."""
    image_id, _, target_label = instance.rpartition("#")
    return image_id, target_label


@dataclass(frozen=True, slots=True)
class PlateImage:
    """One instance: a plate image, the items on it, and the target item acquired.

    ``path`` is ``None`` for the simulator's virtual images. ``sha256`` is the
    digest of the image bytes (or of ``image_id`` for a virtual image), so a
    recording can prove which image it was made from.
    """

    image_id: str
    dish: str
    split: Split
    items: tuple[FoodItem, ...]
    target: FoodItem
    path: Path | None = None
    sha256: str = ""

    @property
    def instance_id(self) -> str:
        """The instance: this image with this target item (``image#label``)."""
        return instance_id(self.image_id, self.target.label)

    @property
    def labels(self) -> tuple[str, ...]:
        """Ground-truth labels of the items on the plate."""
        return tuple(item.label for item in self.items)


@dataclass(frozen=True)
class Dish:
    """A dish: a name, its split, and the sequence of plate images it is eaten through."""

    name: str
    split: Split
    description: str
    images: tuple[PlateImage, ...]

    @property
    def targets(self) -> tuple[FoodItem, ...]:
        """The target item of each step, in eating order."""
        return tuple(image.target for image in self.images)


def virtual_images(name: str, split: Split, items: Sequence[FoodItem]) -> tuple[PlateImage, ...]:
    """The image sequence of a dish eaten one item per step (no real pictures)."""
    images = []
    for step, target in enumerate(items):
        image_id = f"{name}/step-{step + 1}"
        images.append(
            PlateImage(
                image_id=image_id,
                dish=name,
                split=split,
                items=tuple(items[step:]),
                target=target,
                sha256=hashlib.sha256(image_id.encode()).hexdigest(),
            )
        )
    return tuple(images)


# ---------------------------------------------------------------- loading ---


def load_catalog(path: Path | None = None) -> FoodCatalog:
    """Load a food catalog from TOML (the built-in one when ``path`` is None).

    The file's format and checks are :class:`biteask.formats.foods.FoodsFile`.
    """
    data, where = read_toml(path, "foods.toml")
    file = validate_file(FoodsFile, data, where)
    food_actions = {label: spec.action for label, spec in file.foods.items()}
    return FoodCatalog(tuple(file.actions), food_actions, file.aliases())


def load_dishes(catalog: FoodCatalog, path: Path | None = None) -> tuple[Dish, ...]:
    """Load dishes from TOML (the paper's when ``path`` is None), checking every label.

    The file's format and checks are :class:`biteask.formats.dishes.DishesFile`.
    """
    data, where = read_toml(path, "dishes.toml")
    file = validate_file(DishesFile, data, where, {"catalog": catalog})
    dishes = []
    for dish in file.dishes:
        items = [catalog.item(item.label, item.action) for item in dish.items]
        images = virtual_images(dish.name, dish.split, items)
        dishes.append(Dish(dish.name, dish.split, dish.description, images))
    return tuple(dishes)


def default_catalog() -> FoodCatalog:
    """The built-in food catalog."""
    return load_catalog(None)


def split_dishes(dishes: Sequence[Dish], split: Split) -> tuple[Dish, ...]:
    """The dishes of one split, in file order."""
    return tuple(d for d in dishes if d.split == split)
