"""A simulator profile that starts from a built-in one: ``base = "NAME"``.

The rule (docs/simulator.md, "A profile built on another"): every table of
the base the file does not give is the base's; a table the file gives
replaces the base's of that name whole; ``schema``, ``name`` and
``description`` are the file's own. A base is a built-in profile without a
base; anything else is an error naming the file and the field.
"""

from __future__ import annotations

import tomllib
from dataclasses import replace
from importlib import resources
from pathlib import Path

import pytest
from typer.testing import CliRunner

from biteask.backends.simulated.profile import load_simulator_profile
from biteask.cli import app
from biteask.errors import BiteaskInputError
from biteask.foods import default_catalog, load_catalog
from biteask.robot.execution import ExecutionTable
from biteask.robot.fork_report import ForkReportModel

PAPER = resources.files("biteask.data").joinpath("simulator.toml").read_text("utf-8")
SLIPS = resources.files("biteask.data").joinpath("simulator-paper-slips.toml").read_text("utf-8")
PAPER_NAME = 'name = "paper"\n'
RATES = "[execution.actions]\nskewer = 0.71\nscoop = 0.87\ntwirl = 0.80\n"
#: paper-slips' food-on-fork report model (assumed numbers, the defaults).
REPORT = "\n[execution.report]\naccuracy = 0.8\nconcentration = 6.0\nwrong_item_on_fork = 0.5\n"
HEAD = 'schema = "biteask.simulator/3"\n'
M1 = (
    "[m1]\nmargin = 9.0\ntemperature = 0.5\ncall_noise = 0.1\nimage_noise = 0.2\n"
    "rest = -4.0\nerror_margin = 0.0\nerror_gain = 1.0\nerror_noise = 0.3\n"
)


def _write(tmp_path: Path, text: str, name: str = "mine.toml") -> Path:
    path = tmp_path / name
    path.write_text(text, encoding="utf-8")
    return path


def _problem(path: Path) -> str:
    with pytest.raises(BiteaskInputError) as info:
        load_simulator_profile(default_catalog(), path)
    assert info.value.where == str(path)
    return info.value.problem


def test_paper_slips_loads_as_the_full_copy_it_was(tmp_path: Path) -> None:
    # The file before `base`: simulator.toml whole, its name and description
    # paper-slips', and the [execution] table appended.
    slips_head = tomllib.loads(SLIPS)
    description = slips_head["description"]
    assert PAPER_NAME in PAPER
    full = PAPER.replace(PAPER_NAME, 'name = "paper-slips"\n', 1)
    start = full.index("description = ")
    full = full[:start] + f'description = "{description}"' + full[full.index("\n", start) :]
    copy = _write(tmp_path, full + "\n" + RATES + REPORT, "copy.toml")
    catalog = default_catalog()
    slips = load_simulator_profile(catalog, "paper-slips")
    assert slips == load_simulator_profile(catalog, copy)
    paper = load_simulator_profile(catalog, "paper")
    assert replace(slips, name=paper.name, description=paper.description, execution=None) == paper


def test_the_paper_slips_file_holds_only_its_own_tables() -> None:
    data = tomllib.loads(SLIPS)
    assert sorted(data) == ["base", "description", "execution", "name", "schema"]
    assert data["base"] == "paper"
    assert data["execution"] == {
        "actions": {"skewer": 0.71, "scoop": 0.87, "twirl": 0.80},
        "report": {"accuracy": 0.8, "concentration": 6.0, "wrong_item_on_fork": 0.5},
    }


def test_a_users_file_replaces_the_tables_it_gives_and_takes_the_rest(tmp_path: Path) -> None:
    path = _write(tmp_path, HEAD + 'base = "paper"\n' + M1 + "[clutter.m2]\nsalad = 0.5\n")
    profile = load_simulator_profile(default_catalog(), path)
    paper = load_simulator_profile(default_catalog(), "paper")
    assert profile.m1.margin == 9.0 and profile.m1.right_margin == 0.0  # the file's [m1]
    assert profile.m2 == paper.m2 and profile.foods == paper.foods  # the base's
    # [clutter.m2] alone is the whole [clutter] table: clutter.m1 is empty, not paper's.
    assert dict(profile.clutter["m2"]) == {"salad": 0.5}
    assert paper.clutter["m1"]["fruit_salad"] == 0.83 and not profile.clutter["m1"]
    # name and description are the file's own: the stem and none, not paper's.
    assert (profile.name, profile.description) == ("mine", "")
    assert profile.execution is None


def test_a_users_file_may_add_a_table_the_base_lacks(tmp_path: Path) -> None:
    path = _write(tmp_path, HEAD + 'name = "slippy"\nbase = "paper"\n' + RATES + REPORT)
    profile = load_simulator_profile(default_catalog(), path)
    assert profile == replace(
        load_simulator_profile(default_catalog(), "paper-slips"), name="slippy", description=""
    )
    rates = {"skewer": 0.71, "scoop": 0.87, "twirl": 0.8}
    assert profile.execution == ExecutionTable(rates, {}, ForkReportModel())


def test_tables_taken_from_the_base_skip_foods_a_smaller_catalog_lacks(tmp_path: Path) -> None:
    foods = _write(
        tmp_path,
        'schema = "biteask.foods/1"\n[foods.strawberry]\naction = "skewer"\n'
        '[foods.oatmeal]\naction = "scoop"\n',
        "foods.toml",
    )
    catalog = load_catalog(foods)
    path = _write(tmp_path, HEAD + 'base = "paper"\n' + RATES)
    assert sorted(load_simulator_profile(catalog, path).foods) == ["oatmeal", "strawberry"]
    # A [foods] table of the file's own is checked as any file's: every food in the catalog.
    own = _write(tmp_path, HEAD + 'base = "paper"\n[foods.banana]\nm1 = 1.0\n', "own.toml")
    with pytest.raises(BiteaskInputError) as info:
        load_simulator_profile(catalog, own)
    assert info.value.problem == "field `foods.banana`: food 'banana' is not in the food catalog"


ROOTS = "paper, confident-errors, informative"


@pytest.mark.parametrize(
    ("base", "problem"),
    [
        (
            '"nope"',
            f"field `base`: expected the name of a built-in profile without a base ({ROOTS}), "
            "got 'nope'",
        ),
        (
            '"other.toml"',
            f"field `base`: expected the name of a built-in profile without a base ({ROOTS}), "
            "got 'other.toml'",
        ),
        (
            "3",
            f"field `base`: expected the name of a built-in profile without a base ({ROOTS}), "
            "got 3",
        ),
        (
            '"paper-slips"',
            "field `base`: 'paper-slips' has a base of its own ('paper'); a base cannot have "
            f"one: expected the name of a built-in profile without a base ({ROOTS})",
        ),
    ],
)
def test_a_bad_base_names_the_file_and_the_field(tmp_path: Path, base: str, problem: str) -> None:
    _write(tmp_path, PAPER, "other.toml")  # a file is never a base, even one beside this one
    assert _problem(_write(tmp_path, f"{HEAD}base = {base}\n")) == problem


def test_a_profile_with_a_base_has_its_schema(tmp_path: Path) -> None:
    path = _write(tmp_path, 'schema = "biteask.simulator/2"\nbase = "paper"\n')
    assert _problem(path) == (
        "field `schema`: 'biteask.simulator/2', but base 'paper' is 'biteask.simulator/3'; "
        "a profile with a base has its base's schema"
    )
    # No schema at all is the usual error: the base's is never taken.
    missing = _write(tmp_path, 'base = "paper"\n', "none.toml")
    assert "field `schema`" in _problem(missing)


def test_simulator_profile_prints_the_whole_resolved_profile(tmp_path: Path) -> None:
    family = _write(
        tmp_path,
        'schema = "biteask.family/1"\nname = "mine"\ncentre = "paper-slips"\n'
        '[[parameter]]\nfield = "m1.margin"\nrole = "base_error"\nlow = 4.0\nhigh = 5.0\n',
        "family.toml",
    )
    result = CliRunner().invoke(app, ["simulator-profile", "--family", str(family)])
    assert result.exit_code == 0, result.output
    printed = tomllib.loads(result.output)
    assert "base" not in printed
    assert sorted(printed) == [
        "clutter",
        "description",
        "execution",
        "foods",
        "m1",
        "m2",
        "name",
        "schema",
    ]
    paper = tomllib.loads(PAPER)
    assert printed["m2"] == {**paper["m2"], "right_margin": 0.0}
    assert sorted(printed["foods"]) == sorted(paper["foods"])
    assert printed["execution"]["actions"] == {"scoop": 0.87, "skewer": 0.71, "twirl": 0.8}
