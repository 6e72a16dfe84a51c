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
import tomllib
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass, field
from importlib import resources
from pathlib import Path
from typing import Any, Literal

from biteask.errors import BiteaskInputError
from biteask.paths import decode_utf8

Split = Literal["calibration", "test"]
SPLITS: tuple[Split, ...] = ("calibration", "test")
DEFAULT_ACTIONS: tuple[str, ...] = ("skewer", "scoop", "twirl")


def normalise_token(text: str) -> str:
    """Lower-case, trim and squeeze whitespace and punctuation around a token."""
    text = text.strip().lower().replace("_", " ")
    text = re.sub(r"[^\w\s'-]", " ", text)
    return re.sub(r"\s+", " ", text).strip()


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
    """The id of one instance: a plate image and the target item it is about."""
    return f"{image_id}#{target_label}"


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


def read_toml(path: Path | None, builtin: str) -> tuple[dict[str, Any], str]:
    """Parse a TOML file (or the built-in data file ``builtin``); returns (data, where)."""
    if path is None:
        text = resources.files("biteask.data").joinpath(builtin).read_text(encoding="utf-8")
        where = f"built-in {builtin}"
    else:
        where = str(path)
        try:
            raw = path.read_bytes()
        except OSError as exc:
            raise BiteaskInputError(where, f"cannot read the file ({exc.strerror})") from None
        text = decode_utf8(raw, where, "a TOML file")
    try:
        return tomllib.loads(text), where
    except tomllib.TOMLDecodeError as exc:
        raise BiteaskInputError(where, f"is not valid TOML ({exc})") from None


def load_catalog(path: Path | None = None) -> FoodCatalog:
    """Load a food catalog from TOML (the built-in one when ``path`` is None)."""
    data, where = read_toml(path, "foods.toml")
    if data.get("schema") != "biteask.foods/1":
        raise BiteaskInputError(where, 'expected `schema = "biteask.foods/1"` at the top')
    actions = data.get("actions", list(DEFAULT_ACTIONS))
    if (
        not isinstance(actions, list)
        or not actions
        or not all(isinstance(a, str) and a.strip() for a in actions)
    ):
        raise BiteaskInputError(where, "field `actions` must be a non-empty list of strings")
    actions = [normalise_token(a) for a in actions]
    repeated = _first_repeated(actions)
    if repeated is not None:
        raise BiteaskInputError(where, f"field `actions` lists {repeated!r} twice")
    foods = data.get("foods")
    if not isinstance(foods, dict) or not foods:
        raise BiteaskInputError(where, "expected at least one [foods.<label>] table")
    food_actions: dict[str, str] = {}
    aliases: dict[str, str] = {}
    for raw_label, spec in foods.items():
        label = normalise_token(raw_label)
        field_where = f"{where}: [foods.{raw_label}]"
        # "Banana" and "banana" are one label once normalised; the second
        # table would silently replace the first.
        if label in food_actions:
            raise BiteaskInputError(field_where, f"food {label!r} is defined twice")
        if not isinstance(spec, dict):
            raise BiteaskInputError(field_where, "must be a table with an `action` field")
        action = spec.get("action")
        if not isinstance(action, str) or normalise_token(action) not in actions:
            raise BiteaskInputError(
                field_where, f"field `action` must be one of {actions}, got {action!r}"
            )
        food_actions[label] = normalise_token(action)
        spec_aliases = spec.get("aliases", [])
        if not isinstance(spec_aliases, list) or not all(isinstance(a, str) for a in spec_aliases):
            raise BiteaskInputError(field_where, "field `aliases` must be a list of strings")
        for alias in spec_aliases:
            norm = normalise_token(alias)
            if aliases.get(norm, label) != label:
                raise BiteaskInputError(
                    field_where, f"alias {alias!r} is already an alias of {aliases[norm]!r}"
                )
            aliases[norm] = label
    # An alias that is another food's label would never be used (labels are
    # matched first), so the catalog would not mean what it says.
    for alias, label in aliases.items():
        if alias in food_actions and alias != label:
            raise BiteaskInputError(
                f"{where}: [foods.{label}]", f"alias {alias!r} is the label of another food"
            )
    return FoodCatalog(tuple(actions), food_actions, aliases)


def _first_repeated(values: Iterable[str]) -> str | None:
    """The first value seen twice, or ``None``."""
    seen: set[str] = set()
    for value in values:
        if value in seen:
            return value
        seen.add(value)
    return None


def load_dishes(catalog: FoodCatalog, path: Path | None = None) -> tuple[Dish, ...]:
    """Load dishes from TOML (the paper's when ``path`` is None), checking every label."""
    data, where = read_toml(path, "dishes.toml")
    if data.get("schema") != "biteask.dishes/1":
        raise BiteaskInputError(where, 'expected `schema = "biteask.dishes/1"` at the top')
    raw_dishes = data.get("dishes")
    if not isinstance(raw_dishes, list) or not raw_dishes:
        raise BiteaskInputError(where, "expected at least one [[dishes]] table")
    dishes: list[Dish] = []
    seen: set[str] = set()
    for index, raw in enumerate(raw_dishes):
        dish_where = f"{where}: dishes[{index}]"
        if not isinstance(raw, dict):
            raise BiteaskInputError(dish_where, "must be a table")
        name = raw.get("name")
        if not isinstance(name, str) or not name.strip():
            raise BiteaskInputError(dish_where, "field `name` must be a non-empty string")
        if name in seen:
            raise BiteaskInputError(dish_where, f"dish name {name!r} is used twice")
        seen.add(name)
        split = raw.get("split")
        if split not in SPLITS:
            raise BiteaskInputError(
                f"{dish_where} ({name})", f"field `split` must be one of {SPLITS}, got {split!r}"
            )
        raw_items = raw.get("items")
        if not isinstance(raw_items, list) or not raw_items:
            raise BiteaskInputError(
                f"{dish_where} ({name})", "field `items` must be a non-empty list"
            )
        items = [
            _parse_item(catalog, item, f"{dish_where} ({name}).items[{i}]")
            for i, item in enumerate(raw_items)
        ]
        labels = [item.label for item in items]
        repeated = sorted({label for label in labels if labels.count(label) > 1})
        if repeated:
            raise BiteaskInputError(
                f"{dish_where} ({name})",
                f"food {repeated[0]!r} is listed twice; each food is one item of the dish",
            )
        dishes.append(
            Dish(name, split, str(raw.get("description", "")), virtual_images(name, split, items))
        )
    return tuple(dishes)


def _parse_item(catalog: FoodCatalog, raw: object, where: str) -> FoodItem:
    action: str | None = None
    if isinstance(raw, dict):
        label_text, action_text = raw.get("label"), raw.get("action")
        if action_text is not None:
            if (
                not isinstance(action_text, str)
                or normalise_token(action_text) not in catalog.actions
            ):
                raise BiteaskInputError(
                    where, f"field `action` must be one of {catalog.actions}, got {action_text!r}"
                )
            action = normalise_token(action_text)
    else:
        label_text = raw
    if not isinstance(label_text, str):
        raise BiteaskInputError(where, f"expected a food label string, got {label_text!r}")
    label = catalog.canonical_label(label_text)
    if label is None:
        raise BiteaskInputError(
            where, f"unknown food {label_text!r}; add it to the food catalog (--foods)"
        )
    return catalog.item(label, action)


def default_catalog() -> FoodCatalog:
    """The built-in food catalog."""
    return load_catalog(None)


def split_dishes(dishes: Sequence[Dish], split: Split) -> tuple[Dish, ...]:
    """The dishes of one split, in file order."""
    return tuple(d for d in dishes if d.split == split)
