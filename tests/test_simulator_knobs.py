"""The simulator's knobs do what their names say, through the CLI, and bad ones are refused."""

from __future__ import annotations

import json
import math
import re
from importlib import resources
from pathlib import Path
from typing import Any

import pytest
from typer.testing import CliRunner

from biteask.backends.simulated.backend import SimulatedBackend, load_simulator_profile
from biteask.cli import app
from biteask.errors import BiteaskInputError
from biteask.foods import default_catalog

runner = CliRunner()


def _results(tmp_path: Path, name: str, *args: str) -> dict[str, Any]:
    out = tmp_path / name
    result = runner.invoke(app, ["reproduce", "--out", str(out), "--no-plots", *args])
    assert result.exit_code == 0, result.output
    data: dict[str, Any] = json.loads((out / "results.json").read_text())
    return data


def test_no_difficulty_makes_the_baseline_right_first_time(tmp_path: Path) -> None:
    easy = _results(tmp_path, "easy", "--sim-difficulty", "0")
    default = _results(tmp_path, "default")
    for module in ("m1", "m2"):
        assert (
            easy["modules"][module]["baseline"]["test"]["SR"]
            > default["modules"][module]["baseline"]["test"]["SR"]
        )
    # With no food or dish difficulty, m1 names every test item at the first try.
    assert easy["modules"]["m1"]["baseline"]["test"]["FN"] == 0
    assert "difficulty x0" in easy["model"]


def test_a_colder_temperature_makes_the_simulator_more_confident(tmp_path: Path) -> None:
    cold = _results(tmp_path, "cold", "--sim-temperature", "0.5")
    default = _results(tmp_path, "default")
    for module in ("m1", "m2"):
        assert (
            cold["calibration_intervals"][module]["top_mean"]
            > default["calibration_intervals"][module]["top_mean"]
        )


def test_always_query_succeeds_everywhere_at_one_question_per_item(tmp_path: Path) -> None:
    data = _results(tmp_path, "always", "--rules", "baseline,always")
    for module in ("m1", "m2"):
        test = data["modules"][module]["always"]["test"]
        assert test["SR"] == 1.0 and test["Nq"] == data["items"]["test"] == 16
    assert data["end_to_end"]["always"]["test"]["SR"] == 1.0


def test_smaller_batches_and_fewer_timesteps_are_honoured(tmp_path: Path) -> None:
    data = _results(
        tmp_path, "small", "--n-batch", "3", "--max-timesteps", "2", "--epsilons", "0.2,0.4"
    )
    assert data["n_batch"] == 3 and data["max_timesteps"] == 2
    assert [p["epsilon"] for p in data["modules"]["m1"]["rule_2"]["sweep"]] == [0.2, 0.4]
    for module in ("m1", "m2"):
        baseline = data["modules"][module]["baseline"]["test"]
        # 16 items, each one to two timesteps.
        assert 16 <= sum(baseline[k] for k in ("FP", "FN", "TP", "TN")) <= 32


# Section 7 of issue 6: a NaN or infinite knob would poison every confidence
# silently; it is rejected with an error that names the field.


@pytest.mark.parametrize(
    ("knob", "value"),
    [
        ("difficulty_scale", math.nan),
        ("difficulty_scale", math.inf),
        ("temperature_scale", math.nan),
        ("temperature_scale", -math.inf),
    ],
)
def test_non_finite_scales_are_rejected_by_name(knob: str, value: float) -> None:
    with pytest.raises(BiteaskInputError, match=rf"`{knob}` must be a finite number"):
        scales = {"difficulty_scale": 1.0, "temperature_scale": 1.0, knob: value}
        SimulatedBackend(
            default_catalog(),
            difficulty_scale=scales["difficulty_scale"],
            temperature_scale=scales["temperature_scale"],
        )


def test_a_nan_scale_on_the_command_line_exits_with_a_clear_error(tmp_path: Path) -> None:
    result = runner.invoke(
        app, ["reproduce", "--out", str(tmp_path / "x"), "--no-plots", "--sim-difficulty", "nan"]
    )
    assert result.exit_code == 2
    # The option is named, as the user typed it (not the backend's parameter).
    assert "--sim-difficulty" in result.output and "finite" in result.output


def _profile_with(tmp_path: Path, old: str, new: str) -> Path:
    builtin = resources.files("biteask.data").joinpath("simulator.toml").read_text("utf-8")
    assert old in builtin, old
    path = tmp_path / "profile.toml"
    path.write_text(builtin.replace(old, new, 1), encoding="utf-8")
    return path


@pytest.mark.parametrize(
    ("old", "new", "where"),
    [
        (
            "[m1]\nmargin = ",
            "[m1]\nmargin = nan\n# was: ",
            "field `m1.margin`: must be a finite number, got nan",
        ),
        (
            "[m2]\nmargin = ",
            "[m2]\nmargin = inf\n# was: ",
            "field `m2.margin`: must be a finite number, got inf",
        ),
        (
            "temperature = ",
            "temperature = -inf\n# was: ",
            "field `m1.temperature`: must be a finite number, got -inf",
        ),
        (
            "error_noise = ",
            "error_noise = nan\n# was: ",
            "field `m1.error_noise`: must be a finite number, got nan",
        ),
        (
            "[clutter.m1]\n",
            "[clutter.m1]\nextra_dish = nan\n",
            "field `clutter.m1.extra_dish`: must be a finite number, got nan",
        ),
        (
            "[foods.banana]\nm1 = ",
            "[foods.banana]\nm1 = inf\n# was: ",
            "field `foods.banana.m1`: must be a finite number, got inf",
        ),
    ],
)
def test_non_finite_profile_numbers_are_rejected_by_name(
    tmp_path: Path, old: str, new: str, where: str
) -> None:
    # TOML spells nan and inf; the first occurrence of each field is replaced
    # (the [m1] table for temperature and error_noise), the old value commented out.
    path = _profile_with(tmp_path, old, new)
    with pytest.raises(BiteaskInputError) as info:
        load_simulator_profile(default_catalog(), path)
    assert str(info.value) == f"{path}: {where}"


def test_negative_spreads_and_an_error_that_cannot_lead_are_rejected(tmp_path: Path) -> None:
    catalog = default_catalog()
    for old, new, message in (
        # The built-in [m1] has call_noise = 0.18, error_margin = 0.0, error_gain = 1.2.
        (
            "call_noise = ",
            "call_noise = -",
            "field `m1.call_noise`: must be >= 0 (it is a standard deviation), got -0.18",
        ),
        (
            "error_gain = ",
            "error_gain = -",
            "field `m1.error_gain`: must be >= 0, got -1.2",
        ),
        (
            "error_gain = 1.2",
            "error_gain = 0",
            "field `m1.error_gain`: error_margin and error_gain are both 0: "
            "a systematic error must lead",
        ),
    ):
        with pytest.raises(BiteaskInputError, match=re.escape(message)):
            load_simulator_profile(catalog, _profile_with(tmp_path, old, new))


def test_a_schema_2_profile_still_needs_a_positive_error_margin(tmp_path: Path) -> None:
    # /2 has no error_gain: its error leads by error_margin alone, so 0 is refused.
    text = _profile_with(tmp_path, "error_gain = 1.2\n", "").read_text("utf-8")
    text = text.replace('schema = "biteask.simulator/3"', 'schema = "biteask.simulator/2"')
    path = tmp_path / "two.toml"
    path.write_text(_without_v3_fields(text), encoding="utf-8")
    with pytest.raises(BiteaskInputError, match=re.escape(
        "field `m1.error_margin`: must be > 0 (a systematic error leads), got 0.0"
    )):  # fmt: skip
        load_simulator_profile(catalog := default_catalog(), path)
    path.write_text(path.read_text("utf-8").replace("error_margin = 0.0", "error_margin = 2.3"))
    assert load_simulator_profile(catalog, path).m1.error_margin == 2.3


def _without_v3_fields(text: str) -> str:
    """A /3 profile's text without what /2 does not know (name, description, error_gain)."""
    keep = [
        line
        for line in text.splitlines()
        if not line.startswith(("name = ", "description = ", "error_gain = ", "right_margin = "))
    ]
    return "\n".join(keep) + "\n"


def test_a_profile_of_the_old_schema_says_what_to_add(tmp_path: Path) -> None:
    path = _profile_with(
        tmp_path, 'schema = "biteask.simulator/3"', 'schema = "biteask.simulator/1"'
    )
    with pytest.raises(BiteaskInputError, match="error_margin"):
        load_simulator_profile(default_catalog(), path)
