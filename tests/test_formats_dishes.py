"""dishes.toml as one pydantic model, checked against a catalog: each check names file and field."""

from __future__ import annotations

from pathlib import Path

import pytest

from biteask.errors import BiteaskInputError
from biteask.foods import FoodItem, default_catalog, load_dishes

HEAD = 'schema = "biteask.dishes/1"\n'
DISH = '[[dishes]]\nname = "x"\nsplit = "test"\nitems = ["banana"]\n'


def _message(tmp_path: Path, text: str) -> str:
    path = tmp_path / "dishes.toml"
    path.write_text(text, encoding="utf-8")
    with pytest.raises(BiteaskInputError) as info:
        load_dishes(default_catalog(), path)
    assert info.value.where == str(path)
    return info.value.problem


def _items(items: str) -> str:
    return HEAD + DISH.replace('["banana"]', items)


@pytest.mark.parametrize(
    ("text", "expected"),
    [
        (DISH, 'field `schema`: expected `schema = "biteask.dishes/1"` at the top'),
        (HEAD, "field `dishes`: expected at least one [[dishes]] table"),
        (HEAD + "dishes = 3\n", "field `dishes`: Input should be a valid list"),
        (HEAD + "dishes = [3]\n", "field `dishes.0`: must be a table, got 3"),
        (
            HEAD + DISH + 'colour = "red"\n',
            "field `dishes.0.colour`: unknown field; "
            "expected one of description, items, name, split",
        ),
        (HEAD + DISH.replace('name = "x"\n', ""), "field `dishes.0.name`: Field required"),
        (
            HEAD + DISH.replace('name = "x"', 'name = " "'),
            "field `dishes.0.name`: must be a non-empty string",
        ),
        (HEAD + DISH + DISH, "field `dishes.1.name`: dish name 'x' is used twice"),
        (HEAD + DISH.replace('split = "test"\n', ""), "field `dishes.0.split`: Field required"),
        (
            HEAD + DISH.replace('"test"', '"train"'),
            "field `dishes.0.split`: must be one of ('calibration', 'test'), got 'train'",
        ),
        (
            HEAD + DISH + "description = 3\n",
            "field `dishes.0.description`: Input should be a valid string",
        ),
        (_items("[]"), "field `dishes.0.items`: must be a non-empty list"),
        (_items('"banana"'), "field `dishes.0.items`: Input should be a valid list"),
        (
            _items("[3]"),
            "field `dishes.0.items.0`: "
            "expected a food label string or a {label, action} table, got 3",
        ),
        (
            _items('["banana", "pizza"]'),
            "field `dishes.0.items.1`: unknown food 'pizza' of dish 'x'; "
            "add it to the food catalog (--foods)",
        ),
        (_items('[{action = "scoop"}]'), "field `dishes.0.items.0.label`: Field required"),
        (
            _items('[{label = "banana", action = "slurp"}]'),
            "field `dishes.0.items.0.action`: "
            "must be one of ('skewer', 'scoop', 'twirl'), got 'slurp'",
        ),
        (
            _items('[{label = "banana", colour = 3}]'),
            "field `dishes.0.items.0.colour`: unknown field; expected one of action, label",
        ),
        (
            _items('["banana", "grape", "Bananas"]'),
            "field `dishes.0.items.2`: "
            "food 'banana' is listed twice; each food is one item of dish 'x'",
        ),
    ],
)
def test_each_check_names_the_file_and_field(tmp_path: Path, text: str, expected: str) -> None:
    assert _message(tmp_path, text) == expected


def test_items_are_canonical_and_a_table_overrides_the_action(tmp_path: Path) -> None:
    path = tmp_path / "dishes.toml"
    path.write_text(_items('["Bananas", {label = "OATMEAL", action = "Skewer"}]'), encoding="utf-8")
    (dish,) = load_dishes(default_catalog(), path)
    assert dish.targets == (FoodItem("banana", "skewer"), FoodItem("oatmeal", "skewer"))
    assert (dish.name, dish.split, dish.description) == ("x", "test", "")
