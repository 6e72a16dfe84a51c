"""The manifest of ``biteask record``: plate images, their dishes, splits and items.

A manifest is a JSON list of entries (the format of FLAIR's ``manifest.json``)::

    [{"file": "images/dessert/5_color.png",      # relative to the manifest
      "dish": "dessert",
      "items": {"brownie": "skewer", "banana": "skewer", "chocolate sauce": "dip"},
      "split": "calibration"},                    # optional
     …]

Other fields are ignored. Each entry is a :class:`ManifestEntry` (pydantic:
its shape); :func:`load_manifest` adds what needs the food catalog, the
``--test-dish`` option or the other entries. An item whose action is one of
the action space is a *target*: each (image, target) is one instance. Items
whose action is ``null`` or outside the action space (FLAIR's ``dip``) stay
on the plate as context but are not targets; they may have labels the food
catalog does not know. A target's label must be in the catalog. The split of
an entry is its ``split`` field, else ``test`` if its dish is given with
``--test-dish``, else ``calibration``; a dish has one split.
"""

from __future__ import annotations

import hashlib
import json
from collections import Counter
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal

from pydantic import BaseModel, ConfigDict, field_validator

from biteask.errors import BiteaskInputError
from biteask.foods import SPLITS, FoodCatalog, FoodItem, PlateImage, Split, normalise_token
from biteask.io.jsonl import validate
from biteask.paths import decode_utf8

#: Action written for context items whose action the manifest leaves ``null``.
UNKNOWN_ACTION = "unknown"


class ManifestEntry(BaseModel):
    """One entry of a manifest as written: a plate image, its dish, items and split."""

    model_config = ConfigDict(extra="ignore", frozen=True)
    file: str
    dish: str
    items: dict[str, Any]
    split: Literal["calibration", "test"] | None = None

    @field_validator("file", mode="before")
    @classmethod
    def _path(cls, value: object) -> object:
        if not isinstance(value, str) or not value:
            raise ValueError("must be a non-empty path string")
        return value

    @field_validator("dish", mode="before")
    @classmethod
    def _dish(cls, value: object) -> object:
        if not isinstance(value, str) or not value.strip():
            raise ValueError("must be a non-empty string")
        return value

    @field_validator("items", mode="before")
    @classmethod
    def _items(cls, value: object) -> object:
        if not isinstance(value, dict) or not value:
            raise ValueError("must map food labels to actions")
        return value

    @field_validator("split", mode="before")
    @classmethod
    def _split(cls, value: object) -> object:
        if value is not None and value not in SPLITS:
            raise ValueError(f"must be one of {SPLITS}, got {value!r}")
        return value

    def split_given(self, test_dishes: Sequence[str]) -> Split:
        """Its ``split``, else ``test`` for a ``--test-dish``, else ``calibration``."""
        if self.split is not None:
            return self.split
        return "test" if self.dish in test_dishes else "calibration"

    def plate(
        self, catalog: FoodCatalog, where: str, context: Counter[str]
    ) -> tuple[tuple[FoodItem, ...], tuple[FoodItem, ...]]:
        """Every item on the plate and the targets among them; context items are counted."""
        plate: list[FoodItem] = []
        targets: list[FoodItem] = []
        for label_text, action_text in self.items.items():
            action = normalise_token(action_text) if isinstance(action_text, str) else None
            label = catalog.canonical_label(label_text)
            if action is None or action not in catalog.actions:
                # Context only: on the plate, never a target.
                shown = label or normalise_token(label_text)
                context[f"{shown} ({action_text})"] += 1
                plate.append(FoodItem(shown, action or UNKNOWN_ACTION))
                continue
            if label is None:
                raise BiteaskInputError(
                    f"{where}: items.{label_text}",
                    f"unknown food {label_text!r}; add it to the food catalog (--foods), or "
                    "make it context only with action null",
                )
            item = FoodItem(label, action)
            if item in targets:
                raise BiteaskInputError(
                    f"{where}: items.{label_text}", f"names food {label!r} twice"
                )
            plate.append(item)
            targets.append(item)
        return tuple(plate), tuple(targets)

    @property
    def image_id(self) -> str:
        """The image's id in instance names: the path without FLAIR's ``images/``."""
        return self.file.removeprefix("images/")


@dataclass(frozen=True)
class ManifestImage:
    """One plate image of a manifest: its instances (one per target) and context items."""

    entry: int
    file: str
    path: Path
    image_id: str
    dish: str
    split: Split
    items: tuple[FoodItem, ...]
    targets: tuple[FoodItem, ...]
    sha256: str

    def instances(self) -> tuple[PlateImage, ...]:
        """One :class:`PlateImage` per target item."""
        return tuple(
            PlateImage(
                self.image_id, self.dish, self.split, self.items, target, self.path, self.sha256
            )
            for target in self.targets
        )


@dataclass(frozen=True)
class Manifest:
    """The images of a manifest, and what was set aside while reading it."""

    path: Path
    images: tuple[ManifestImage, ...]
    context_items: Counter[str] = field(default_factory=Counter)
    images_without_targets: tuple[str, ...] = ()

    @property
    def instances(self) -> tuple[PlateImage, ...]:
        """Every instance, in manifest order."""
        return tuple(inst for image in self.images for inst in image.instances())


def load_manifest(path: Path, catalog: FoodCatalog, test_dishes: Sequence[str] = ()) -> Manifest:
    """Read and check a manifest (see the module docstring for the format)."""
    raw = read_json(path, "the manifest", "a manifest (a JSON list of image entries)")
    if not isinstance(raw, list) or not raw:
        raise BiteaskInputError(str(path), "must be a non-empty JSON list of image entries")
    _check_test_dishes(raw, test_dishes)
    entries = [_entry(path, index, raw_entry) for index, raw_entry in enumerate(raw)]
    images: list[ManifestImage] = []
    context: Counter[str] = Counter()
    no_targets: list[str] = []
    dish_split: dict[str, tuple[Split, int]] = {}
    ids: dict[str, int] = {}
    for index, entry in enumerate(entries):
        where = f"{path}: entry {index} ({entry.file})"
        split = entry.split_given(test_dishes)
        first = dish_split.setdefault(entry.dish, (split, index))
        if first[0] != split:
            raise BiteaskInputError(
                where,
                f"dish {entry.dish!r} is {split} here but {first[0]} in "
                f"entry {first[1]}; a dish has one split",
            )
        plate, targets = entry.plate(catalog, where, context)
        image_path = (path.parent / entry.file).resolve()
        if not image_path.is_file():
            raise BiteaskInputError(f"{where}: file", f"no such image file: {image_path}")
        if entry.image_id in ids:
            raise BiteaskInputError(where, f"repeats the image of entry {ids[entry.image_id]}")
        ids[entry.image_id] = index
        if not targets:
            no_targets.append(entry.file)
            continue
        digest = hashlib.sha256(image_path.read_bytes()).hexdigest()
        images.append(
            ManifestImage(
                index,
                entry.file,
                image_path,
                entry.image_id,
                entry.dish,
                split,
                plate,
                targets,
                digest,
            )
        )
    if not images:
        raise BiteaskInputError(
            str(path),
            f"no entry has a target item (an action of {catalog.actions}); nothing to record",
        )
    return Manifest(path, tuple(images), context, tuple(no_targets))


def _entry(path: Path, index: int, raw: object) -> ManifestEntry:
    """Entry ``index`` as a :class:`ManifestEntry`; a problem names the entry and field."""
    where = f"{path}: entry {index}"
    if not isinstance(raw, dict):
        raise BiteaskInputError(where, "must be a JSON object")
    file = raw.get("file")
    if isinstance(file, str) and file:
        where = f"{where} ({file})"
    return validate(ManifestEntry, raw, where)


def _check_test_dishes(raw: list[Any], test_dishes: Sequence[str]) -> None:
    dishes_seen = {e.get("dish") for e in raw if isinstance(e, dict)}
    for test_dish in test_dishes:
        if test_dish not in dishes_seen:
            raise BiteaskInputError(
                f"option --test-dish {test_dish}",
                f"no entry of the manifest has this dish; dishes: {sorted(map(str, dishes_seen))}",
            )


def read_json(path: Path, what: str, expected: str) -> Any:
    """A JSON file, with errors that name the file, and the line and column of bad JSON."""
    try:
        data = path.read_bytes()
    except IsADirectoryError:
        raise BiteaskInputError(str(path), f"is a folder, not {expected}") from None
    except OSError as exc:
        raise BiteaskInputError(str(path), f"cannot read {what} ({exc.strerror})") from None
    text = decode_utf8(data, str(path), expected)
    try:
        return json.loads(text)
    except json.JSONDecodeError as exc:
        raise BiteaskInputError(
            f"{path}:{exc.lineno}", f"is not valid JSON at column {exc.colno}: {exc.msg}"
        ) from None
