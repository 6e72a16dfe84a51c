"""Families of simulator profiles: ``--sim-profile family:N`` and ``biteask simulator-profile``.

Drawn values are worked out here from the documented rule (docs/simulator.md,
"A family of profiles"), not read back from the code that draws them.
"""

from __future__ import annotations

import hashlib
import json
import math
import tomllib
from importlib import resources
from pathlib import Path

import numpy as np
import pytest
import typer
from typer.testing import CliRunner

from biteask.backends.simulated.family import draw_profile, drawn_toml, load_family
from biteask.backends.simulated.profile import load_simulator_profile
from biteask.cli import app
from biteask.cli.family import family_profiles
from biteask.foods import load_catalog

CATALOG = load_catalog()


def _default_file() -> dict[str, object]:
    text = resources.files("biteask.data").joinpath("family-default.toml").read_text("utf-8")
    return tomllib.loads(text)


def _expected(k: int) -> dict[str, float]:
    """Profile k's values: sha256 seed, one u per parameter in file order, then the draw."""
    digest = hashlib.sha256(f"biteask.family/1:default:{k}".encode()).digest()
    rng = np.random.default_rng(int.from_bytes(digest[:8], "big"))
    out: dict[str, float] = {}
    for spec in _default_file()["parameter"]:  # type: ignore[attr-defined]
        u = rng.random()
        low, high = spec["low"], spec["high"]
        if spec.get("draw", "uniform") == "log-uniform":
            value = math.exp(math.log(low) + u * (math.log(high) - math.log(low)))
        else:
            value = low + u * (high - low)
        out[spec["field"]] = round(value, 3)
    return out


def test_a_drawn_profile_from_its_seed() -> None:
    family = load_family(CATALOG)
    paper = load_simulator_profile(CATALOG, "paper")
    profile = draw_profile(family, 3)
    expected = _expected(3)
    assert len(expected) == 11
    for field, value in expected.items():
        parts = field.split(".")
        if parts[0] == "execution":
            assert profile.execution is not None
            assert profile.execution.actions[parts[2]] == value
        else:
            assert getattr(profile.module(parts[0]), parts[1]) == value
    # Every number the family does not vary is the paper profile's.
    assert profile.m1.temperature == paper.m1.temperature
    assert profile.m2.image_noise == paper.m2.image_noise
    assert profile.foods == paper.foods and profile.clutter == paper.clutter
    assert profile.name == "family-3"


def test_the_written_profile_is_the_drawn_one(tmp_path: Path) -> None:
    family = load_family(CATALOG)
    path = tmp_path / "p.toml"
    path.write_text(drawn_toml(family, 7), encoding="utf-8")
    assert load_simulator_profile(CATALOG, path) == draw_profile(family, 7)


def test_printed_by_simulator_profile() -> None:
    result = CliRunner().invoke(app, ["simulator-profile", "--family", "default", "--index", "2"])
    assert result.exit_code == 0, result.output
    assert result.output == drawn_toml(load_family(CATALOG), 2)
    assert 'name = "family-2"' in result.output


def test_prefix_stability(tmp_path: Path) -> None:
    five = family_profiles("family:5", tmp_path / "a", None, "simulated")
    twenty = family_profiles("family:20", tmp_path / "b", None, "simulated")
    assert five is not None and twenty is not None
    assert len(five.paths) == 5 and len(twenty.paths) == 20
    for mine, theirs in zip(five.paths, twenty.paths[:5], strict=True):
        assert Path(mine).name == Path(theirs).name
        assert Path(mine).read_bytes() == Path(theirs).read_bytes()
    assert Path(twenty.paths[5]).read_bytes() != Path(twenty.paths[4]).read_bytes()


GOOD = """schema = "biteask.family/1"
name = "mine"
[[parameter]]
field = "m1.margin"
role = "base_error"
low = 4.0
high = 5.0
"""


@pytest.mark.parametrize(
    ("change", "where"),
    [
        (("high = 5.0\n", ""), "field `parameter.0.high`: Field required"),
        (("high = 5.0", "high = 3.0"), "field `parameter.0.high`: must be >= low (4.0)"),
        (
            ('"m1.margin"', '"execution.actions.skewer"'),
            "field `parameter.0.high`: must be a probability in [0, 1]",
        ),
        (('"m1.margin"', '"m2.call_noise"'), "field `parameter.0.low`"),
        (('"m1.margin"', '"m1.colour"'), "field `parameter.0.field`: 'm1.colour' is not"),
        (('"base_error"', '"vibes"'), "field `parameter.0.role`"),
        (("low = 4.0", "low = -4.0\ndraw = 'log-uniform'"), "must be > 0 for a log-uniform"),
        (('name = "mine"\n', ""), "field `name`: Field required"),
    ],
)
def test_bad_family_files(tmp_path: Path, change: tuple[str, str], where: str) -> None:
    path = tmp_path / "bad.toml"
    text = GOOD.replace(*change)
    if "call_noise" in text:
        text = text.replace("low = 4.0", "low = -0.5")
    path.write_text(text, encoding="utf-8")
    result = CliRunner().invoke(app, ["simulator-profile", "--family", str(path)])
    assert result.exit_code == 2, result.output
    assert str(path) in result.output and where in result.output, result.output


def test_a_users_family_and_its_centre(tmp_path: Path) -> None:
    path = tmp_path / "mine.toml"
    path.write_text(GOOD, encoding="utf-8")
    family = load_family(CATALOG, path)
    profile = draw_profile(family, 0)
    assert 4.0 <= profile.m1.margin <= 5.0 and profile.execution is None
    path.write_text(GOOD.replace('name = "mine"', 'name = "mine"\ncentre = "nope.toml"'), "utf-8")
    result = CliRunner().invoke(app, ["simulator-profile", "--family", str(path)])
    assert result.exit_code == 2 and "field `centre`" in result.output, result.output


@pytest.mark.parametrize("value", ["family:0", "family:x", "family:default:", "family:2,paper"])
def test_bad_counts(tmp_path: Path, value: str) -> None:
    result = CliRunner().invoke(
        app, ["study", "--seeds", "1", "--out", str(tmp_path / "s"), "--sim-profile", value]
    )
    assert result.exit_code == 2 and "family:N" in result.output, result.output


def test_reproduce_refuses_a_family(tmp_path: Path) -> None:
    result = CliRunner().invoke(
        app, ["reproduce", "--out", str(tmp_path / "r"), "--sim-profile", "family:3"]
    )
    assert result.exit_code == 2, result.output
    assert "biteask study --sim-profile family:3" in result.output
    assert len(result.output.strip().splitlines()) == 1


SMALL = ["--rules", "baseline,rule_2,expected_cost", "--epsilons", "0.2,0.4", "--n-batch", "3"]
SMALL += ["--max-timesteps", "2", "--workers", "1", "--no-plots"]


def test_a_small_family_study(tmp_path: Path) -> None:
    out = tmp_path / "study"
    result = CliRunner().invoke(
        app, ["study", "--seeds", "2", "--out", str(out), "--sim-profile", "family:2", *SMALL]
    )
    assert result.exit_code == 0, result.output
    doc = json.loads((out / "study.json").read_text("utf-8"))
    assert doc["profile_order"] == ["family-0", "family-1"]
    assert (out / "profiles" / "family-1.toml").is_file()
    family = doc["family"]
    assert family["name"] == "default" and family["targets"]["m1"] == 0.64
    ratios: dict[tuple[str, str, str], float | None] = {}
    for name in ("family-0", "family-1"):
        drawn = family["profiles"][name]
        assert drawn["parameters"] == _expected(int(name[-1]))
        for scope in ("m1", "m2", "end_to_end"):
            random = doc["profiles"][name]["frontier"][scope]["random"]
            ends = {p["knob"]: p["sr"]["mean"] for p in random}
            halfway = ends[0.0] + 0.5 * (ends[1.0] - ends[0.0])
            assert drawn["halfway_targets"][scope] == pytest.approx(halfway, abs=1e-6)
            for kind, cell in (("fixed", drawn[scope]["rule_2"]),
                               ("halfway", drawn[scope]["rule_2"]["halfway"])):  # fmt: skip
                assert {"questions", "random_questions", "ratio"} <= set(cell)
                if cell["ratio"] is not None:
                    assert cell["ratio"] == pytest.approx(
                        cell["questions"] / cell["random_questions"], abs=1e-5
                    )
                ratios[(name, scope, kind)] = cell["ratio"]
    for scope in ("m1", "m2", "end_to_end"):
        for kind in ("fixed", "halfway"):
            worst = family["worst"][scope]["rule_2"]
            worst = worst if kind == "fixed" else worst["halfway"]
            mine = {n: r for (n, s, k), r in ratios.items() if s == scope and k == kind}
            reached = {n: r for n, r in mine.items() if r is not None}
            if reached:
                assert worst["ratio"] == max(reached.values())
                assert reached[worst["profile"]] == worst["ratio"]
            assert list(worst["no_ratio"]) == [n for n, r in mine.items() if r is None]
    assert "## Family default: worst ratio to random" in (out / "study.md").read_text("utf-8")


def test_the_study_app_alone_takes_a_family() -> None:
    from biteask.cli.study import register

    alone = typer.Typer()

    @alone.callback()
    def _root() -> None:
        """study only."""

    register(alone)
    result = CliRunner().invoke(alone, ["study", "--help"])
    assert "family:N" in result.output


def test_the_option_names_a_family_and_a_count() -> None:
    from biteask.backends.simulated.family import parse_family_option

    assert parse_family_option("family:4") == ("default", 4)
    assert parse_family_option("family:default:4") == ("default", 4)
    assert parse_family_option("family:my/wide.toml:20") == ("my/wide.toml", 20)
    assert parse_family_option("paper") is None
    assert parse_family_option("family.toml") is None
