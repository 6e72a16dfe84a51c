"""foods.toml as one pydantic model: each check names the file and field and what was expected."""

from __future__ import annotations

from pathlib import Path

import pytest
from pydantic import ValidationError

from biteask.errors import BiteaskInputError
from biteask.foods import load_catalog
from biteask.formats.foods import FoodsFile

GOOD = """\
schema = "biteask.foods/1"
actions = ["skewer", "scoop"]
[foods.banana]
action = "skewer"
[foods.oatmeal]
action = "scoop"
aliases = ["porridge"]
"""


def _message(tmp_path: Path, text: str) -> str:
    """The problem ``load_catalog`` reports, after the file's name (which it must start with)."""
    path = tmp_path / "foods.toml"
    path.write_text(text, encoding="utf-8")
    with pytest.raises(BiteaskInputError) as info:
        load_catalog(path)
    assert info.value.where == str(path)
    return info.value.problem


@pytest.mark.parametrize(
    ("text", "expected"),
    [
        # schema: missing or another one (nothing else is read then)
        (
            GOOD.replace("biteask.foods/1", "biteask.foods/2"),
            'field `schema`: expected `schema = "biteask.foods/1"` at the top',
        ),
        (
            GOOD.replace('schema = "biteask.foods/1"\n', ""),
            'field `schema`: expected `schema = "biteask.foods/1"` at the top',
        ),
        # an unknown field, at the top or in a food's table
        (
            GOOD.replace("actions =", "colour = 1\nactions ="),
            "field `colour`: unknown field; expected one of actions, foods, schema",
        ),
        (
            GOOD + "colour = 3\n",  # under [foods.oatmeal]
            "field `foods.oatmeal.colour`: unknown field; expected one of action, aliases",
        ),
        # the action space
        (
            GOOD.replace('["skewer", "scoop"]', "[]"),
            "field `actions`: must be a non-empty list of strings",
        ),
        (
            GOOD.replace('["skewer", "scoop"]', '["skewer", " "]'),
            "field `actions`: must be a non-empty list of strings",
        ),
        (
            GOOD.replace('["skewer", "scoop"]', '"skewer"'),
            "field `actions`: Input should be a valid list",
        ),
        (
            GOOD.replace('["skewer", "scoop"]', '["skewer", 3]'),
            "field `actions.1`: Input should be a valid string",
        ),
        (
            GOOD.replace('["skewer", "scoop"]', '["skewer", "scoop", "Skewer"]'),
            "field `actions`: lists 'skewer' twice",
        ),
        # the foods table
        (
            'schema = "biteask.foods/1"\n',
            "field `foods`: expected at least one [foods.<label>] table",
        ),
        (
            'schema = "biteask.foods/1"\nfoods = 3\n',
            "field `foods`: Input should be a valid dictionary",
        ),
        (
            GOOD.replace('[foods.banana]\naction = "skewer"\n', '[foods]\nbanana = "skewer"\n'),
            "field `foods.banana`: must be a table, got 'skewer'",
        ),
        (GOOD + "[foods.grape]\n", "field `foods.grape.action`: Field required"),
        (
            GOOD + '[foods.grape]\naction = "slurp"\n',
            "field `foods.grape.action`: must be one of ['skewer', 'scoop'], got 'slurp'",
        ),
        (
            GOOD + '[foods.grape]\naction = "skewer"\naliases = "grapes"\n',
            "field `foods.grape.aliases`: Input should be a valid list",
        ),
        # one label, one meaning
        (
            GOOD + '[foods.Banana]\naction = "scoop"\n',
            "field `foods.Banana`: food 'banana' is defined twice",
        ),
        (
            GOOD + '[foods.grape]\naction = "skewer"\naliases = ["Porridge"]\n',
            "field `foods.grape.aliases`: alias 'Porridge' is already an alias of 'oatmeal'",
        ),
        (
            GOOD + '[foods.grape]\naction = "skewer"\naliases = ["bananas", "banana"]\n',
            "field `foods.grape.aliases`: alias 'banana' is the label of another food",
        ),
    ],
)
def test_each_check_names_the_file_and_field(tmp_path: Path, text: str, expected: str) -> None:
    assert _message(tmp_path, text) == expected


def test_spellings_are_normalised_and_the_default_action_space_applies(tmp_path: Path) -> None:
    path = tmp_path / "foods.toml"
    path.write_text(
        'schema = "biteask.foods/1"\n[foods."Mashed_Potatoes"]\naction = "Scoop."\n'
        'aliases = ["Mash!"]\n',
        encoding="utf-8",
    )
    catalog = load_catalog(path)
    assert catalog.actions == ("skewer", "scoop", "twirl")  # the default
    assert catalog.food_actions == {"mashed potatoes": "scoop"}
    assert catalog.aliases == {"mash": "mashed potatoes"}


def test_the_model_is_frozen_and_the_builtin_catalog_is_valid() -> None:
    import tomllib
    from importlib import resources

    data = tomllib.loads(resources.files("biteask.data").joinpath("foods.toml").read_text("utf-8"))
    file = FoodsFile.model_validate(data)
    assert len(file.foods) == len(load_catalog().labels)
    with pytest.raises(ValidationError):
        file.actions = []
