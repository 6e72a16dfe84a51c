"""The modules file: the pipeline as data; each bad file names the file and the field."""

from __future__ import annotations

from pathlib import Path

import pytest

from biteask.errors import BiteaskInputError
from biteask.foods import FoodItem, default_catalog
from biteask.formats.modules import load_modules
from biteask.spec import M1, M2, QueryType

EXAMPLE = Path(__file__).parent.parent / "examples" / "three_modules.toml"
HEAD = 'schema = "biteask.modules/1"\n[[modules]]\nbuiltin = "m1"\n[[modules]]\nbuiltin = "m2"\n'
M3 = (
    '[[modules]]\nname = "m3"\ntitle = "bite size selector m3"\nquery_type = "action"\n'
    'upstream = "m2"\nanswers = ["small", "large"]\nquestion = "Action: {upstream}"\n'
    '[modules.truth]\ndefault = "small"\nby_food = {rice = "large"}\n'
)


def _message(tmp_path: Path, text: str) -> str:
    path = tmp_path / "modules.toml"
    path.write_text(text, encoding="utf-8")
    with pytest.raises(BiteaskInputError) as info:
        load_modules(path, default_catalog())
    assert str(path) in info.value.where
    return info.value.problem


def test_the_example_is_m1_m2_then_a_bite_size_module_told_m2s_action() -> None:
    m1, m2, m3 = load_modules(EXAMPLE, default_catalog())
    assert m1 is M1 and m2 is M2
    assert (m3.name, m3.upstream, m3.query_type) == ("m3", M2, QueryType.ACTION)
    assert m3.space(default_catalog()) == ("small", "medium", "large")
    # Read from the file's per-food table; a food it does not list takes the default.
    assert m3.truth(FoodItem("rice", "scoop")) == "large"
    assert m3.truth(FoodItem("spaghetti", "twirl")) == "small"
    assert m3.truth(FoodItem("banana", "skewer")) == "medium"
    assert m3.question("skewer") == "Action: skewer\nHow large a bite?"
    assert "Bite sizes: small, medium, large." in m3.prompt(default_catalog())
    assert m3.simulator is not None and m3.simulator["margin"] == 2.5


def test_one_module_and_an_item_field_as_truth(tmp_path: Path) -> None:
    path = tmp_path / "one.toml"
    path.write_text('schema = "biteask.modules/1"\n[[modules]]\nbuiltin = "m1"\n')
    assert load_modules(path) == (M1,)
    path.write_text(
        HEAD
        + M3.replace('default = "small"\nby_food = {rice = "large"}', 'field = "action"').replace(
            '["small", "large"]', '["skewer", "scoop", "twirl"]'
        )
    )
    assert load_modules(path)[2].truth(FoodItem("rice", "scoop")) == "scoop"


@pytest.mark.parametrize(
    ("text", "expected"),
    [
        ("[[modules]]\n", 'field `schema`: expected `schema = "biteask.modules/1"` at the top'),
        (
            HEAD.replace('"m2"', '"m9"'),
            "field `modules.1.builtin`: unknown built-in module 'm9'; expected m1, m2",
        ),
        (
            HEAD + M3.replace('title = "bite size selector m3"\n', ""),
            "field `modules.2.title`: missing (a module that is not `builtin` needs it)",
        ),
        (HEAD + M3.replace('"action"', '"smell"'), "field `modules.2.query_type`:"),
        (
            HEAD + M3.replace('upstream = "m2"', 'upstream = "m7"'),
            "field `modules.2.upstream`: 'm7' is not an earlier module",
        ),
        (
            HEAD + M3.replace('default = "small"', 'default = "huge"'),
            "field `modules.2.truth.default`: 'huge' is not one of the answers ['small', 'large']",
        ),
        (
            HEAD + M3.replace('{rice = "large"}', '{pizza = "large"}'),
            "field `modules.2.truth.by_food.pizza`: is not a food of the catalog",
        ),
        (
            HEAD + M3.replace('default = "small"\n', ""),
            "field `modules.2.truth.by_food`: has no answer for 'strawberry'",
        ),
        (
            HEAD + M3.replace('["small", "large"]', '["small", "small"]'),
            "field `modules.2.answers`: must be a non-empty list of distinct answers",
        ),
        (HEAD + M3 + M3, "field `modules.3.name`: module 'm3' appears twice"),
        (
            HEAD + M3.replace('name = "m3"', 'name = "m3"\ncolour = 1'),
            "field `modules.2.colour`: unknown field",
        ),
        (
            HEAD + M3.replace('upstream = "m2"', 'upstream = "m1"'),
            "field `modules`: module m3 is told m1's answer, but follows m2",
        ),
        (
            HEAD.replace('builtin = "m1"\n[[modules]]\n', ""),
            "field `modules`: the first module (m2) must name the plate's items",
        ),
        (
            HEAD + '[[modules]]\nbuiltin = "m1"\nname = "x"\n',
            "field `modules.2.name`: a built-in module takes no other field",
        ),
        (
            HEAD + M3 + "[modules.simulator]\nmargin = 1.0\n",
            "field `modules.2.simulator.temperature`: Field required",
        ),
    ],
)
def test_each_check_names_the_file_and_field(tmp_path: Path, text: str, expected: str) -> None:
    assert _message(tmp_path, text).startswith(expected)


def test_a_missing_file_names_the_option(tmp_path: Path) -> None:
    with pytest.raises(BiteaskInputError) as info:
        load_modules(tmp_path / "none.toml")
    assert info.value.where == "--modules"
