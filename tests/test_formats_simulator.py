"""simulator.toml as one pydantic model, checked against a catalog: each check names file and field.

Each case edits the built-in profile in one place; the built-in ``[m1]`` has
margin 4.6, temperature 0.71, image_noise 0.33, and ``[foods.strawberry]``
(the first food) confusable = ["raspberry", "cherry tomato"], wrong_action "scoop".
"""

from __future__ import annotations

from importlib import resources
from pathlib import Path

import pytest

from biteask.backends.simulated.backend import load_simulator_profile
from biteask.errors import BiteaskInputError
from biteask.foods import default_catalog, load_catalog

BUILTIN = resources.files("biteask.data").joinpath("simulator.toml").read_text("utf-8")
STRAWBERRY = 'confusable = ["raspberry", "cherry tomato"]'


def _edited(old: str, new: str) -> str:
    assert old in BUILTIN, old
    return BUILTIN.replace(old, new, 1)


def _message(tmp_path: Path, text: str) -> str:
    path = tmp_path / "simulator.toml"
    path.write_text(text, encoding="utf-8")
    with pytest.raises(BiteaskInputError) as info:
        load_simulator_profile(default_catalog(), path)
    assert info.value.where == str(path)
    return info.value.problem


MODULE_FIELDS = (
    "call_noise, error_gain, error_margin, error_noise, image_noise, margin, rest, "
    "right_margin, temperature"
)


@pytest.mark.parametrize(
    ("old", "new", "expected"),
    [
        (
            'schema = "biteask.simulator/3"',
            'schema = "x"',
            'field `schema`: expected `schema = "biteask.simulator/3"` at the top',
        ),
        (
            "[m2]\n",
            "[m9]\n",
            "field `m9`: unknown field; expected one of "
            "clutter, description, execution, foods, m1, m2, name, schema",
        ),
        (
            "[m1]\nmargin",
            "[m1]\ncolour = 1\nmargin",
            f"field `m1.colour`: unknown field; expected one of {MODULE_FIELDS}",
        ),
        ("[m1]\nmargin = 4.6\n", "[m1]\n", "field `m1.margin`: Field required"),
        (
            "[m1]\nmargin = 4.6",
            "[m1]\nmargin = '4.7'",
            "field `m1.margin`: must be a number, got '4.7'",
        ),
        (
            "[m1]\nmargin = 4.6",
            "[m1]\nmargin = true",
            "field `m1.margin`: must be a number, got True",
        ),
        ("temperature = 0.71", "temperature = 0", "field `m1.temperature`: must be > 0, got 0.0"),
        (
            "image_noise = 0.33",
            "image_noise = -1",
            "field `m1.image_noise`: must be >= 0 (it is a standard deviation), got -1.0",
        ),
        (
            "[clutter.m2]\n",
            "[clutter.m3]\n",
            "field `clutter.m3`: unknown field; expected one of m1, m2",
        ),
        (
            "[clutter.m2]\n",
            "[clutter]\nm2 = 3\n",
            "field `clutter.m2`: Input should be a valid dictionary",
        ),
        (
            "[foods.strawberry]\n",
            "[foods.pizza]\n",
            "field `foods.pizza`: food 'pizza' is not in the food catalog",
        ),
        (
            "[foods.oatmeal]\n",
            "[foods.strawberries]\n",
            "field `foods.strawberries`: food 'strawberry' is described twice",
        ),
        (
            "[foods.strawberry]\n",
            "[foods.strawberry]\ncolour = 1\n",
            "field `foods.strawberry.colour`: unknown field; "
            "expected one of confusable, m1, m2, wrong_action",
        ),
        (
            "[foods.strawberry]\nm1 = 0.0",
            '[foods.strawberry]\nm1 = "hard"',
            "field `foods.strawberry.m1`: must be a number, got 'hard'",
        ),
        (
            STRAWBERRY,
            'confusable = ["raspberry", "cherry tomato", "grape", "apple"]',
            "field `foods.strawberry.confusable`: must list at most 3 foods, got 4",
        ),
        (
            STRAWBERRY,
            'confusable = ["raspberry", "pizza"]',
            "field `foods.strawberry.confusable`: "
            "'pizza' is not another catalog food (or is repeated)",
        ),
        (
            STRAWBERRY,
            'confusable = ["raspberry", "Strawberries"]',
            "field `foods.strawberry.confusable`: "
            "'Strawberries' is not another catalog food (or is repeated)",
        ),
        (
            STRAWBERRY,
            'confusable = ["raspberry", "raspberries"]',
            "field `foods.strawberry.confusable`: "
            "'raspberries' is not another catalog food (or is repeated)",
        ),
        (
            'wrong_action = "scoop"',
            'wrong_action = "slurp"',
            "field `foods.strawberry.wrong_action`: "
            "must be one of ('skewer', 'scoop', 'twirl'), got 'slurp'",
        ),
    ],
)
def test_each_check_names_the_file_and_field(
    tmp_path: Path, old: str, new: str, expected: str
) -> None:
    assert _message(tmp_path, _edited(old, new)) == expected


def test_the_old_schema_says_what_to_add(tmp_path: Path) -> None:
    text = _edited('schema = "biteask.simulator/3"', 'schema = "biteask.simulator/1"')
    assert _message(tmp_path, text).startswith(
        'field `schema`: schema "biteask.simulator/1" predates systematic errors: '
        "add `error_margin`, `error_gain` and `error_noise` to [m1] and [m2]"
    )


def test_food_labels_are_read_as_catalog_labels(tmp_path: Path) -> None:
    path = tmp_path / "simulator.toml"
    path.write_text(
        _edited("[foods.strawberry]\n", "[foods.Strawberries]\n").replace(
            STRAWBERRY, 'confusable = ["Raspberries", "cherry tomatoes"]', 1
        ),
        encoding="utf-8",
    )
    profile = load_simulator_profile(default_catalog(), path)
    assert profile.foods["strawberry"].confusable == ("raspberry", "cherry tomato")
    assert "Strawberries" not in profile.foods


def test_the_builtin_profile_skips_foods_a_smaller_catalog_lacks(tmp_path: Path) -> None:
    # A file must describe only catalog foods; the built-in profile covers the
    # built-in catalog, so with a smaller one its other foods are left out.
    foods = tmp_path / "foods.toml"
    foods.write_text(
        'schema = "biteask.foods/1"\n[foods.strawberry]\naction = "skewer"\n'
        '[foods.oatmeal]\naction = "scoop"\n',
        encoding="utf-8",
    )
    catalog = load_catalog(foods)
    profile = load_simulator_profile(catalog)
    assert sorted(profile.foods) == ["oatmeal", "strawberry"]
    # raspberry and cherry tomato are not in this catalog: no confusables left.
    assert profile.foods["strawberry"].confusable == ()
    copy = tmp_path / "simulator.toml"
    copy.write_text(BUILTIN, encoding="utf-8")
    with pytest.raises(BiteaskInputError) as info:
        load_simulator_profile(catalog, copy)
    # The first food of the file, strawberry, names raspberry first.
    assert info.value.problem == (
        "field `foods.strawberry.confusable`: 'raspberry' is not another catalog food "
        "(or is repeated)"
    )
