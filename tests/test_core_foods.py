"""Food catalog and dishes: the paper's built-ins, canonical labels, and bad TOML files."""

from __future__ import annotations

from pathlib import Path

import pytest

from biteask.errors import BiteaskInputError
from biteask.foods import (
    DEFAULT_ACTIONS,
    FoodCatalog,
    FoodItem,
    default_catalog,
    load_catalog,
    load_dishes,
    normalise_token,
    split_dishes,
    virtual_images,
)


@pytest.fixture(scope="module")
def catalog() -> FoodCatalog:
    return load_catalog()


# ------------------------------------------------------------ built-ins ---


def test_builtin_dishes_are_the_papers(catalog: FoodCatalog) -> None:
    dishes = load_dishes(catalog)
    calibration = split_dishes(dishes, "calibration")
    test = split_dishes(dishes, "test")
    assert len(calibration) == 6
    assert len(test) == 4
    assert sum(len(d.images) for d in calibration) == 14  # 2 + 2 + 2 + 3 + 2 + 3
    assert sum(len(d.images) for d in test) == 16  # 6 + 4 + 3 + 3
    assert [len(d.images) for d in calibration] == [2, 2, 2, 3, 2, 3]
    assert [len(d.images) for d in test] == [6, 4, 3, 3]
    fruit = next(d for d in test if d.name == "fruit_salad")
    assert [t.label for t in fruit.targets] == [
        "watermelon", "banana", "cantaloupe", "honeydew", "grape", "blueberry",
    ]  # fmt: skip
    assert len(dishes) == 10


def test_builtin_dish_images_eat_one_item_per_step(catalog: FoodCatalog) -> None:
    dish = next(d for d in load_dishes(catalog) if d.name == "fettuccine_chicken_broccoli")
    assert [img.labels for img in dish.images] == [
        ("fettuccine", "chicken", "broccoli"),
        ("chicken", "broccoli"),
        ("broccoli",),
    ]
    assert [img.target.label for img in dish.images] == ["fettuccine", "chicken", "broccoli"]
    assert dish.images[0].target.action == "twirl"
    assert dish.images[1].target.action == "skewer"
    assert dish.images[0].instance_id == "fettuccine_chicken_broccoli/step-1#fettuccine"
    assert all(img.split == "calibration" for img in dish.images)
    assert len({img.sha256 for img in dish.images}) == 3


def test_builtin_catalog(catalog: FoodCatalog) -> None:
    assert catalog.actions == DEFAULT_ACTIONS == ("skewer", "scoop", "twirl")
    assert catalog.action_of("spaghetti") == "twirl"
    assert catalog.action_of("oatmeal") == "scoop"
    assert catalog.action_of("strawberry") == "skewer"
    assert default_catalog() == catalog
    with pytest.raises(KeyError):
        catalog.action_of("pizza")


@pytest.mark.parametrize(
    ("text", "label"),
    [
        ("Fettucine", "fettuccine"),  # the paper's spelling, an alias
        ("fettuccine", "fettuccine"),
        ("  FETTUCCINE noodles ", "fettuccine"),
        ("Strawberries", "strawberry"),
        ("grapes", "grape"),  # plural -s, not listed
        ("Grapes.", "grape"),  # punctuation
        ("cantaloupes", "cantaloupe"),
        ("mangoes", "mango"),  # plural -es
        ("olives", "olive"),  # -es form tried first, then -s
        ("cherries", "cherry"),
        ("Cherry Tomatoes", "cherry tomato"),
        ("tomatoes", "cherry tomato"),  # an alias
        ("mashed_potatoes", "mashed potatoes"),
        ("green bean", "green beans"),
        ("blueberries", "blueberry"),
    ],
)
def test_canonical_label(catalog: FoodCatalog, text: str, label: str) -> None:
    assert catalog.canonical_label(text) == label


@pytest.mark.parametrize("text", ["pizza", "peaches", "", "   "])
def test_canonical_label_unknown(catalog: FoodCatalog, text: str) -> None:
    assert catalog.canonical_label(text) is None


def test_normalise_token() -> None:
    assert normalise_token("  Mashed_Potatoes!! ") == "mashed potatoes"


def test_virtual_images() -> None:
    items = [FoodItem("banana", "skewer"), FoodItem("oatmeal", "scoop")]
    images = virtual_images("d", "test", items)
    assert [img.image_id for img in images] == ["d/step-1", "d/step-2"]
    assert images[0].items == tuple(items)
    assert images[1].items == (items[1],)
    assert images[1].path is None


# ----------------------------------------------------------- bad files ---

GOOD_FOODS = """\
schema = "biteask.foods/1"
actions = ["skewer", "scoop"]
[foods.banana]
action = "skewer"
[foods.oatmeal]
action = "scoop"
aliases = ["porridge"]
"""


def _write(tmp_path: Path, name: str, text: str) -> Path:
    path = tmp_path / name
    path.write_text(text, encoding="utf-8")
    return path


def _dishes_error(tmp_path: Path, catalog: FoodCatalog, text: str) -> BiteaskInputError:
    path = _write(tmp_path, "dishes.toml", text)
    with pytest.raises(BiteaskInputError) as info:
        load_dishes(catalog, path)
    assert str(path) in str(info.value)
    assert info.value.where.startswith(str(path))
    return info.value


def test_custom_files_load(tmp_path: Path) -> None:
    catalog = load_catalog(_write(tmp_path, "foods.toml", GOOD_FOODS))
    assert catalog.actions == ("skewer", "scoop")
    assert catalog.canonical_label("Porridge") == "oatmeal"
    dishes = load_dishes(
        catalog,
        _write(
            tmp_path,
            "dishes.toml",
            'schema = "biteask.dishes/1"\n'
            "[[dishes]]\n"
            'name = "breakfast"\nsplit = "test"\n'
            'items = ["bananas", {label = "oatmeal", action = "skewer"}]\n',
        ),
    )
    assert len(dishes) == 1
    assert dishes[0].targets == (FoodItem("banana", "skewer"), FoodItem("oatmeal", "skewer"))


def test_invalid_toml_names_file_and_line(tmp_path: Path, catalog: FoodCatalog) -> None:
    text = 'schema = "biteask.dishes/1"\n[[dishes]]\nname = = "x"\n'
    error = _dishes_error(tmp_path, catalog, text)
    assert "TOML" in str(error)
    assert "line 3" in str(error)
    path = _write(tmp_path, "foods.toml", "schema = 'biteask.foods/1'\nactions = [skewer]\n")
    with pytest.raises(BiteaskInputError, match="line 2") as info:
        load_catalog(path)
    assert str(path) in str(info.value)


def test_missing_schema(tmp_path: Path, catalog: FoodCatalog) -> None:
    error = _dishes_error(tmp_path, catalog, '[[dishes]]\nname = "x"\nsplit = "test"\nitems = []\n')
    assert "schema" in str(error)
    path = _write(tmp_path, "foods.toml", GOOD_FOODS.replace("biteask.foods/1", "biteask.foods/9"))
    with pytest.raises(BiteaskInputError, match="schema") as info:
        load_catalog(path)
    assert str(path) in str(info.value)


def test_unknown_food_names_the_dish_and_the_label(tmp_path: Path, catalog: FoodCatalog) -> None:
    text = (
        'schema = "biteask.dishes/1"\n'
        '[[dishes]]\nname = "ok"\nsplit = "test"\nitems = ["banana"]\n'
        '[[dishes]]\nname = "bad"\nsplit = "test"\nitems = ["banana", "pizza"]\n'
    )
    error = _dishes_error(tmp_path, catalog, text)
    assert error.problem == (
        "field `dishes.1.items.1`: unknown food 'pizza' of dish 'bad'; "
        "add it to the food catalog (--foods)"
    )


def test_bad_split(tmp_path: Path, catalog: FoodCatalog) -> None:
    text = (
        'schema = "biteask.dishes/1"\n[[dishes]]\nname = "x"\nsplit = "train"\nitems = ["banana"]\n'
    )
    error = _dishes_error(tmp_path, catalog, text)
    assert error.problem == (
        "field `dishes.0.split`: must be one of ('calibration', 'test'), got 'train'"
    )


@pytest.mark.parametrize("items", ["[]", '"banana"'])
def test_empty_or_non_list_items(tmp_path: Path, catalog: FoodCatalog, items: str) -> None:
    text = f'schema = "biteask.dishes/1"\n[[dishes]]\nname = "x"\nsplit = "test"\nitems = {items}\n'
    error = _dishes_error(tmp_path, catalog, text)
    assert "items" in str(error)


def test_no_dishes(tmp_path: Path, catalog: FoodCatalog) -> None:
    error = _dishes_error(tmp_path, catalog, 'schema = "biteask.dishes/1"\n')
    assert "dishes" in str(error)


def test_duplicate_dish_name(tmp_path: Path, catalog: FoodCatalog) -> None:
    dish = '[[dishes]]\nname = "x"\nsplit = "test"\nitems = ["banana"]\n'
    error = _dishes_error(tmp_path, catalog, 'schema = "biteask.dishes/1"\n' + dish + dish)
    assert "twice" in str(error)


def test_bad_action_in_a_dish_item(tmp_path: Path, catalog: FoodCatalog) -> None:
    text = (
        'schema = "biteask.dishes/1"\n[[dishes]]\nname = "x"\nsplit = "test"\n'
        'items = [{label = "banana", action = "slurp"}]\n'
    )
    error = _dishes_error(tmp_path, catalog, text)
    assert "slurp" in str(error)
    assert "action" in str(error)


def test_bad_action_in_the_catalog(tmp_path: Path) -> None:
    text = GOOD_FOODS.replace('action = "scoop"', 'action = "slurp"')
    path = _write(tmp_path, "foods.toml", text)
    with pytest.raises(BiteaskInputError) as info:
        load_catalog(path)
    message = str(info.value)
    assert str(path) in message
    assert "slurp" in message
    assert "oatmeal" in message


def test_catalog_without_foods(tmp_path: Path) -> None:
    path = _write(tmp_path, "foods.toml", 'schema = "biteask.foods/1"\n')
    with pytest.raises(BiteaskInputError) as info:
        load_catalog(path)
    assert str(path) in str(info.value)


def test_missing_file_is_an_input_error(tmp_path: Path, catalog: FoodCatalog) -> None:
    path = tmp_path / "nope.toml"
    with pytest.raises(BiteaskInputError) as info:
        load_dishes(catalog, path)
    assert str(path) in str(info.value)


def test_non_utf8_file_is_an_input_error(tmp_path: Path, catalog: FoodCatalog) -> None:
    path = tmp_path / "latin1.toml"
    path.write_bytes(b'schema = "biteask.dishes/1"\n# caf\xe9\n')
    with pytest.raises(BiteaskInputError) as info:
        load_dishes(catalog, path)
    assert str(info.value) == (
        f"{path}: is not UTF-8 text (byte 0xe9 at byte offset 33, line 2); "
        "expected a TOML file saved as UTF-8"
    )


def test_input_error_is_a_value_error() -> None:
    error = BiteaskInputError("somewhere.toml", "broken")
    assert isinstance(error, ValueError)
    assert str(error) == "somewhere.toml: broken"


def test_a_food_listed_twice_in_a_dish_is_rejected(tmp_path: Path) -> None:
    path = tmp_path / "dishes.toml"
    path.write_text(
        'schema = "biteask.dishes/1"\n'
        '[[dishes]]\nname = "fruit"\nsplit = "test"\nitems = ["banana", "grape", "Bananas"]\n'
    )
    with pytest.raises(BiteaskInputError) as info:
        load_dishes(default_catalog(), path)
    assert str(info.value) == (
        f"{path}: field `dishes.0.items.2`: food 'banana' is listed twice; "
        "each food is one item of dish 'fruit'"
    )


def test_the_simulator_runs_with_a_smaller_food_catalog(tmp_path: Path) -> None:
    from biteask.backends.simulated.backend import SimulatedBackend
    from biteask.protocol.run import run_protocol

    foods = tmp_path / "foods.toml"
    foods.write_text(
        'schema = "biteask.foods/1"\nactions = ["skewer", "scoop"]\n'
        '[foods.banana]\naction = "skewer"\n[foods.oatmeal]\naction = "scoop"\n'
        '[foods.grape]\naction = "skewer"\n'
    )
    dishes = tmp_path / "dishes.toml"
    dishes.write_text(
        'schema = "biteask.dishes/1"\n'
        '[[dishes]]\nname = "breakfast"\nsplit = "calibration"\nitems = ["banana", "oatmeal"]\n'
        '[[dishes]]\nname = "snack"\nsplit = "test"\nitems = ["grape", "banana"]\n'
    )
    catalog = load_catalog(foods)
    result = run_protocol(SimulatedBackend(catalog, seed=1), load_dishes(catalog, dishes), catalog)
    # Four items, at most T = 5 timesteps each, per module and rule.
    assert 2 <= result.results[("m1", "baseline", "test")].n <= 10
    assert result.calibration.m2.n_entries == 3  # banana+oatmeal, then oatmeal


@pytest.mark.parametrize(
    ("text", "expected"),
    [
        (
            GOOD_FOODS + '[foods.Banana]\naction = "scoop"\n',
            "field `foods.Banana`: food 'banana' is defined twice",
        ),
        (
            GOOD_FOODS + '[foods.grape]\naction = "skewer"\naliases = ["porridge"]\n',
            "field `foods.grape.aliases`: alias 'porridge' is already an alias of 'oatmeal'",
        ),
        (
            GOOD_FOODS + '[foods.grape]\naction = "skewer"\naliases = ["banana"]\n',
            "field `foods.grape.aliases`: alias 'banana' is the label of another food",
        ),
        (
            GOOD_FOODS.replace('["skewer", "scoop"]', '["skewer", "scoop", "Skewer"]'),
            "field `actions`: lists 'skewer' twice",
        ),
    ],
)
def test_a_catalog_that_says_one_thing_twice_is_rejected(
    tmp_path: Path, text: str, expected: str
) -> None:
    # Before, the later entry silently replaced the earlier one.
    path = _write(tmp_path, "foods.toml", text)
    with pytest.raises(BiteaskInputError) as info:
        load_catalog(path)
    assert str(info.value) == f"{path}: {expected}"
