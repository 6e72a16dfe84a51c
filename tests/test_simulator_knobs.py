"""The simulator's knobs do what their names say, through the CLI."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

from typer.testing import CliRunner

from biteask.cli import app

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
